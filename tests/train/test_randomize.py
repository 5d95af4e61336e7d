"""Domain randomisation and the YOLO dataset writer (no torch needed)."""

from __future__ import annotations

import numpy as np
import pytest

from twinspect.core import TwinspectError
from twinspect.synth.scenes import motor_like_model
from twinspect.train import DomainRandomizer, RandomizationConfig, mask_box, write_yolo_dataset
from twinspect.train.textures import TEXTURE_KINDS, random_texture, value_noise
from twinspect.train.yolo_dataset import read_yolo_labels, yolo_label_line

SMALL = RandomizationConfig(width=128, height=96)


@pytest.fixture(scope="module")
def motor():
    return motor_like_model()


@pytest.fixture(scope="module")
def randomizer(motor):
    with DomainRandomizer(motor, SMALL) as dr:
        yield dr


def test_mask_box():
    m = np.zeros((10, 20), bool)
    assert mask_box(m) is None
    m[2:5, 7:9] = True
    assert mask_box(m) == (7, 2, 9, 5)


@pytest.mark.parametrize("kind", TEXTURE_KINDS)
def test_textures(kind, rng):
    t = random_texture(rng, 40, 60, kinds=(kind,))
    assert t.shape == (40, 60, 3) and t.dtype == np.float32 and 0 <= t.min() and t.max() <= 255
    with pytest.raises(ValueError, match="texture kinds"):
        random_texture(rng, 4, 4, kinds=("marble",))


def test_value_noise_range(rng):
    n = value_noise(rng, 30, 50)
    assert n.shape == (30, 50) and abs(n.min()) < 1e-5 and abs(n.max() - 1) < 1e-3


def test_samples_have_exact_boxes(randomizer):
    boxes = 0
    for seed in range(12):
        s = randomizer.sample(np.random.default_rng(seed))
        assert s.rgb.shape == (96, 128, 3) and s.rgb.dtype == np.uint8
        assert s.intrinsics.shape == (96, 128)
        if s.box_xyxy is None:
            assert s.pose is None and s.visible_fraction == 0.0
            continue
        boxes += 1
        # the box is the visible-pixel box: the model rendered alone covers at least the box' edge rows/columns
        x0, y0, x1, y1 = s.box_xyxy
        assert 0 <= x0 < x1 <= 128 and 0 <= y0 < y1 <= 96
        alone = randomizer._objects[0].render(s.pose, s.intrinsics).mask
        assert alone[:, x0].any() and alone[:, x1 - 1].any() and alone[y0].any() and alone[y1 - 1].any()
        assert SMALL.min_visible - 1e-9 <= s.visible_fraction <= 1.0
    assert boxes >= 9


def test_samples_are_deterministic(randomizer):
    a = randomizer.sample(np.random.default_rng([3, 1]))
    b = randomizer.sample(np.random.default_rng([3, 1]))
    c = randomizer.sample(np.random.default_rng([3, 2]))
    np.testing.assert_array_equal(a.rgb, b.rgb)
    assert a.box_xyxy == b.box_xyxy
    assert not np.array_equal(a.rgb, c.rgb)


def test_negative_images(motor):
    with DomainRandomizer(motor, RandomizationConfig(width=64, height=48, negative_p=1.0)) as dr:
        s = dr.sample(np.random.default_rng(0))
    assert s.box_xyxy is None and s.pose is None


def test_config_validation():
    with pytest.raises(TwinspectError, match="object_size"):
        RandomizationConfig(object_size=(0.5, 0.2))
    with pytest.raises(TwinspectError, match="at least 32x32"):
        RandomizationConfig(width=16)
    with pytest.raises(TwinspectError, match="distractors"):
        RandomizationConfig(distractors=(3, 1))


def test_label_line_round_trip():
    line = yolo_label_line((10, 20, 50, 60), 200, 100)
    assert line == "0 0.150000 0.400000 0.200000 0.400000"
    with pytest.raises(TwinspectError, match="inside the 200x100 image"):
        yolo_label_line((10, 20, 250, 60), 200, 100)


def test_write_dataset(tmp_path, motor):
    ds = write_yolo_dataset(tmp_path / "ds", motor, 6, imgsz=64, seed=5, config=SMALL, val_fraction=0.3)
    assert (ds.n_train, ds.n_val) == (4, 2)
    root = tmp_path / "ds"
    imgs = sorted((root / "images" / "train").glob("*.png")) + sorted((root / "images" / "val").glob("*.png"))
    labels = sorted((root / "labels" / "train").glob("*.txt")) + sorted((root / "labels" / "val").glob("*.txt"))
    assert [p.stem for p in imgs] == [p.stem for p in labels] == [f"{i:06d}" for i in range(6)]
    from twinspect.io.images import read_rgb

    assert read_rgb(imgs[0]).shape == (48, 64, 3)  # long side = imgsz
    yaml = (root / "data.yaml").read_text()
    assert f'path: "{root}"' in yaml and "train: images/train" in yaml and 'names:\n  0: "motor_like"' in yaml
    # the labels are the randomizer's exact boxes, normalised
    with DomainRandomizer(motor, SMALL, seed=5) as dr:
        s = dr.sample(np.random.default_rng([5, 0]))
    lab = read_yolo_labels(labels[0], 128, 96)
    if s.box_xyxy is None:
        assert lab.shape == (0, 5)
    else:
        np.testing.assert_allclose(lab[0, 1:], s.box_xyxy, atol=1e-3)
    n_boxes = sum(len(read_yolo_labels(p, 1, 1)) for p in labels)
    assert n_boxes == ds.n_boxes
    # rewriting with fewer images leaves no stale file
    write_yolo_dataset(root, motor, 3, imgsz=64, seed=5, config=SMALL)
    assert len(list((root / "images").rglob("*.png"))) == 3


def test_write_dataset_refuses_a_foreign_folder(tmp_path, motor):
    (tmp_path / "mine.txt").write_text("keep me")
    with pytest.raises(TwinspectError, match="holds no dataset.json"):
        write_yolo_dataset(tmp_path, motor, 2, imgsz=64, config=SMALL)


# ----------------------------------------------------------------------------------------------- several models
@pytest.fixture(scope="module")
def two_models():
    from dataclasses import replace

    import trimesh

    from twinspect.cad.model import Part, TwinModel

    box = trimesh.creation.box(extents=(40.0, 30.0, 20.0))
    v = np.asarray(box.vertices, np.float32)
    v[:, 2] -= v[:, 2].min()
    block = TwinModel(v, np.asarray(box.faces), np.full((len(v), 3), (200, 40, 40), np.uint8),
                      np.zeros(len(box.faces), np.int16), (Part(0, "block", "block", (200, 40, 40)),), name="block")
    return [replace(motor_like_model(), name="motor"), block]


def test_several_models_are_labelled_by_class(two_models):
    cfg = RandomizationConfig(width=160, height=120, object_size=(0.2, 0.5), negative_p=0.0, distractors=(0, 1))
    from twinspect.render import create_renderer

    alone = [create_renderer(m, "moderngl") for m in two_models]
    classes_seen, both = set(), 0
    with DomainRandomizer(two_models, cfg) as dr:
        assert dr.models == two_models
        for seed in range(10):
            s = dr.sample(np.random.default_rng(seed))
            ids = [o.class_id for o in s.objects]
            assert len(ids) == len(set(ids)) and set(ids) <= {0, 1}
            classes_seen |= set(ids)
            both += len(ids) == 2
            for o in s.objects:
                x0, y0, x1, y1 = o.box_xyxy
                assert 0 <= x0 < x1 <= 160 and 0 <= y0 < y1 <= 120
                assert cfg.label_min_visible <= o.visible_fraction <= 1.0
                # the box holds this model's visible pixels: it lies inside the box of the model rendered alone
                fx0, fy0, fx1, fy1 = mask_box(alone[o.class_id].render(o.pose, s.intrinsics).mask)
                assert fx0 <= x0 and fy0 <= y0 and x1 <= fx1 and y1 <= fy1
    for r in alone:
        r.close()
    assert classes_seen == {0, 1} and both >= 3


def test_dataset_of_several_models(tmp_path, two_models):
    cfg = RandomizationConfig(width=96, height=72, object_size=(0.2, 0.5), negative_p=0.0)
    ds = write_yolo_dataset(tmp_path / "ds", two_models, 6, imgsz=64, seed=2, config=cfg, val_fraction=0.3)
    assert "names:\n  0: \"motor\"\n  1: \"block\"\n" in ds.data_yaml.read_text()
    lines = [ln for f in sorted((tmp_path / "ds" / "labels").rglob("*.txt")) for ln in f.read_text().splitlines()]
    assert len(lines) == ds.n_boxes > 6 and {ln.split()[0] for ln in lines} == {"0", "1"}
    with pytest.raises(TwinspectError, match="distinct"):
        write_yolo_dataset(tmp_path / "bad", [two_models[0], two_models[0]], 2, imgsz=64, config=cfg)
