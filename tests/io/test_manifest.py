"""The run manifest: a unit is done only with the same inputs, the same settings and intact files; another
dataset's output is refused; a broken manifest is an error unless the run is redone."""

import json

import pytest

from twinspect.core import DataFormatError
from twinspect.io.atomic import OutputError
from twinspect.io.manifest import MANIFEST_FILE, RunManifest, dataset_identity, folder_digest


@pytest.fixture
def dataset(tmp_path):
    ds = tmp_path / "ds"
    for name in ("000000", "000001"):
        (ds / "scenes" / name / "rgb").mkdir(parents=True)
        (ds / "scenes" / name / "rgb" / "000000.png").write_bytes(b"png")
        (ds / "scenes" / name / "scene_camera.json").write_text("{}")
    (ds / "camera.json").write_text('{"fx": 1}')
    return ds


def _identity(ds):
    return dataset_identity(ds, [p.name for p in (ds / "scenes").iterdir()])


def _unit(out, name, text="result"):
    f = out / "scenes" / name / "results" / "000000.json"
    f.parent.mkdir(parents=True, exist_ok=True)
    f.write_text(text)
    return [f]


def test_identity_follows_the_content_not_the_path(dataset, tmp_path):
    a = _identity(dataset)
    moved = tmp_path / "moved"
    dataset.rename(moved)
    assert _identity(moved)["sha256"] == a["sha256"]
    (moved / "camera.json").write_text('{"fx": 2}')
    assert _identity(moved)["sha256"] != a["sha256"]
    assert dataset_identity(moved, ["000000"])["sha256"] != _identity(moved)["sha256"]


def test_folder_digest_sees_images_and_files(dataset):
    scene = dataset / "scenes" / "000000"
    d0 = folder_digest(scene, ["scene_camera.json"], ["rgb"])
    (scene / "rgb" / "000000.png").write_bytes(b"png2")
    d1 = folder_digest(scene, ["scene_camera.json"], ["rgb"])
    (scene / "scene_camera.json").write_text('{"0": 1}')
    assert len({d0, d1, folder_digest(scene, ["scene_camera.json"], ["rgb"])}) == 3


def test_done_only_when_everything_matches(dataset, tmp_path):
    out = tmp_path / "out"
    m = RunManifest.open(out, _identity(dataset), {"images": True})
    m.record("000000", "in0", _unit(out, "000000"))
    again = RunManifest.open(out, _identity(dataset), {"images": True})
    assert again.is_done("000000", "in0")
    assert not again.is_done("000001", "in0")  # never finished
    assert not again.is_done("000000", "other inputs")
    assert not RunManifest.open(out, _identity(dataset), {"images": False}).is_done("000000", "in0")
    f = out / "scenes" / "000000" / "results" / "000000.json"
    f.write_text("")  # 0 bytes
    assert not again.is_done("000000", "in0")
    f.write_text("tampered")
    assert not again.is_done("000000", "in0")
    f.unlink()
    assert not again.is_done("000000", "in0")


def test_record_removes_files_no_longer_made(dataset, tmp_path):
    out = tmp_path / "out"
    m = RunManifest.open(out, _identity(dataset), {"images": True})
    img = out / "scenes" / "000000" / "images" / "000000_rgb.png"
    img.parent.mkdir(parents=True)
    img.write_bytes(b"img")
    m.record("000000", "in0", [*_unit(out, "000000"), img])
    m2 = RunManifest.open(out, _identity(dataset), {"images": False})
    m2.record("000000", "in0", _unit(out, "000000"))
    assert not img.exists() and not img.parent.exists()
    assert m2.is_done("000000", "in0")


def test_another_dataset_is_refused(dataset, tmp_path):
    out = tmp_path / "out"
    RunManifest.open(out, _identity(dataset), {}).record("000000", "in0", _unit(out, "000000"))
    other = dict(_identity(dataset), sha256="0" * 64, path="elsewhere")
    for resume in (True, False):
        with pytest.raises(OutputError, match=r"holds the output of another dataset .* not of elsewhere"):
            RunManifest.open(out, other, {}, resume=resume)


def test_broken_manifest(dataset, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    for text in ("", "{bad", json.dumps({"format": "something else"}), json.dumps([1])):
        (out / MANIFEST_FILE).write_text(text)
        with pytest.raises(DataFormatError, match=r"manifest\.json.*pass --no-resume"):
            RunManifest.open(out, _identity(dataset), {})
        assert RunManifest.open(out, _identity(dataset), {}, resume=False).units == {}
