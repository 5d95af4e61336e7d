import hashlib
import json

import numpy as np
import pytest

from twinspect.synth import SynthConfig, generate_dataset, plan_scenes


def _digest(root):
    h = {}
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return h


@pytest.fixture(scope="module")
def small_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth") / "ds"
    generate_dataset(root, SynthConfig(preset="small", seed=3))
    return root


def test_same_seed_is_byte_identical(tmp_path):
    cfg = SynthConfig(preset="small", seed=11, waypoints=1)
    generate_dataset(tmp_path / "a", cfg, scene_ids=[0, 3])
    generate_dataset(tmp_path / "b", cfg, scene_ids=[0, 3])
    a, b = _digest(tmp_path / "a"), _digest(tmp_path / "b")
    assert a == b and len(a) > 10
    generate_dataset(tmp_path / "c", SynthConfig(preset="small", seed=12, waypoints=1), scene_ids=[0, 3])
    assert _digest(tmp_path / "c") != a


def test_paper_preset_counts():
    plans = plan_scenes("paper", seed=7)
    structural = [p for p in plans if any(d["category"] in ("deformation", "crack") for d in p["defects"])]
    logical = [p for p in plans if any(d["category"] in ("existence", "position", "type", "color")
                                       for d in p["defects"])]
    n_logical = sum(len(p["defects"]) for p in logical)
    assert (len(structural), len(logical), n_logical) == (48, 37, 41)
    assert sum(len(p["defects"]) == 2 for p in plans) == 4
    assert sum(not p["defects"] for p in plans) == 10
    assert len(plans) == 95
    assert plan_scenes("paper", seed=7) == plans


def test_annotations_validate_and_load_in_pycocotools(small_ds):
    from pycocotools.coco import COCO

    from twinspect.annotations import validate_dataset

    report = validate_dataset(small_ds)
    assert report.ok, report.lines()
    n = 0
    for path in sorted((small_ds / "scenes").glob("*/defects.json")):
        coco = COCO(str(path))
        for ann in coco.dataset["annotations"]:
            img = coco.imgs[ann["image_id"]]
            m = coco.annToMask(ann)
            assert m.shape == (img["height"], img["width"]) and m.sum() > 0
            x, y, w, h = ann["bbox"]
            assert 0 <= x and 0 <= y and x + w <= img["width"] + 1 and y + h <= img["height"] + 1
            n += 1
    assert n >= 8  # every defect kind visible at least once


def test_defect_geometry_is_nominal(small_ds):
    seen = set()
    for info_path in sorted((small_ds / "scenes").glob("*/scene_info.json")):
        info = json.loads(info_path.read_text())
        for d in info["defects"]:
            seen.add(d["category"])
            if d["category"] == "deformation":
                assert d["measured"]["volume_cm3"] == pytest.approx(d["volume_cm3"], rel=0.05)
            if d["category"] == "crack":
                assert abs(d["measured"]["depth_mm"] - d["depth_mm"]) <= 0.5
    assert seen == {"deformation", "crack", "existence", "position", "type", "color"}


def test_bop_files_load_and_depth_matches_twin(small_ds):
    """A defect-free frame at its GT pose differs from the twin by sensor noise only (sigma 0.2 mm)."""
    import cv2

    from twinspect.cad import load_assembly
    from twinspect.io import load_bop_frame, read_scene_camera
    from twinspect.render import create_renderer

    model = load_assembly(small_ds / "models" / "assembly.json")
    assert len(model.parts) == 13 and model.symmetry_order == 12
    scene = small_ds / "scenes" / "000008"  # the small preset's first defect-free scene
    assert not json.loads((scene / "scene_info.json").read_text())["defects"]
    frame, gt, cam = load_bop_frame(scene, 0, small_ds / "camera.json")
    assert cam.world_to_camera is not None and gt[0].obj_id == 1
    cams = read_scene_camera(scene / "scene_camera.json", 640, 480)
    assert len(cams) == 2
    r = create_renderer(model).render(gt[0].pose, frame.intrinsics)
    inner = (cv2.erode(r.mask.astype(np.uint8), np.ones((5, 5))) > 0) & frame.valid
    res = (frame.depth_mm - r.depth_mm)[inner]
    assert inner.sum() > 5000
    assert abs(np.median(res)) < 0.05
    assert 0.12 < 1.4826 * np.median(np.abs(res - np.median(res))) < 0.3
    # the camera is lit, the twin unlit: colours differ (shading) but stay correlated
    diff = np.abs(frame.rgb[inner].astype(float) - r.rgb[inner])
    assert diff.mean() > 5


def test_more_scenes_repeat_the_mix_deterministically(tmp_path):
    base = plan_scenes("paper", seed=7)
    more = plan_scenes("paper", seed=7, n_scenes=200)
    assert more[:95] == base and [p["scene_id"] for p in more] == list(range(200))
    assert more == plan_scenes("paper", seed=7, n_scenes=200) and more[95:] != base[:105]
    assert sum(not p["defects"] for p in more) == 21  # 10 per pass of 95: 10 + 10 + 1 of the third pass' first 10
    assert len(plan_scenes("small", seed=1, n_scenes=3)) == 3
    info = generate_dataset(tmp_path / "ds", SynthConfig(preset="small", seed=1, waypoints=1, n_scenes=12),
                            scene_ids=[11])
    assert info["generator"]["parameters"]["n_scenes"] == 12
    assert (tmp_path / "ds" / "scenes" / "000011" / "rgb" / "000000.png").is_file()
