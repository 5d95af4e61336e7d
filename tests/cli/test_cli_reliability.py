"""The command line under hostile input: one line on stderr, exit code 2, no traceback, nothing half-written."""

import json
import os
import shutil

import pytest

from tests.io.test_atomic import unwritable
from twinspect.cli import main

DEEP = "[" * 5000 + "]" * 5000


@pytest.fixture(scope="module")
def files(small_inspected):
    ds, pred = small_inspected
    scene = ds / "scenes" / "000004"
    return {"ds": ds, "pred": pred, "--model": ds / "models" / "assembly.json", "--camera": ds / "camera.json",
            "--rgb": scene / "rgb" / "000000.png", "--depth": scene / "depth" / "000000.png"}


def _single(files, out, **over):
    a = {k: files[k] for k in ("--model", "--camera", "--rgb", "--depth")}
    a.update(over)
    return ["inspect", *[x for k, v in a.items() for x in (k, str(v))], "--out", str(out), "-q"]


def _one_line_error(capsys, expect):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "Traceback" not in err, err
    assert expect in " ".join(err.split()), err


@pytest.mark.parametrize("content, expect", [
    ("[]", "holds no pose"),
    ('{"0": []}', "holds no pose"),
    (DEEP, "pose.json: JSON nested too deep"),
])
def test_bad_pose_files(files, tmp_path, capsys, content, expect):
    (tmp_path / "pose.json").write_text(content)
    assert main(_single(files, tmp_path / "o", **{"--pose": tmp_path / "pose.json"})) == 2
    _one_line_error(capsys, expect)


@pytest.mark.parametrize("option", ["--camera", "--model"])
def test_deep_camera_and_assembly(files, tmp_path, capsys, option):
    (tmp_path / "deep.json").write_text(DEEP)
    assert main(_single(files, tmp_path / "o", **{option: tmp_path / "deep.json"})) == 2
    _one_line_error(capsys, "deep.json: JSON nested too deep")


@pytest.mark.parametrize("value, expect", [(True, "camera fx must be a number, got True (bool)"),
                                           ("572.4", "camera fx must be a number, got '572.4' (str)")])
def test_camera_fx_of_the_wrong_type(files, tmp_path, capsys, value, expect):
    cam = json.loads(files["--camera"].read_text())
    (tmp_path / "camera.json").write_text(json.dumps({**cam, "fx": value}))
    assert main(_single(files, tmp_path / "o", **{"--camera": tmp_path / "camera.json"})) == 2
    _one_line_error(capsys, expect)


def _out_cases(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    return {"an existing file": (f, "is a file; expected a folder"),
            "a path under a file": (f / "sub", "afile is a file, expected a folder"),
            "an unwritable folder": (tmp_path / "ro", "not writable")}


@pytest.mark.parametrize("case", ["an existing file", "a path under a file", "an unwritable folder"])
@pytest.mark.parametrize("command", ["inspect", "inspect --dataset", "evaluate --out"])
def test_out_that_cannot_be_written(files, tmp_path, capsys, case, command):
    out, expect = _out_cases(tmp_path)[case]
    if command == "inspect":
        argv = _single(files, out)
    elif command == "inspect --dataset":
        argv = ["inspect", "--dataset", str(files["ds"]), "--out", str(out), "-q"]
    else:
        argv = ["evaluate", "--dataset", str(files["ds"]), "--predictions", str(files["pred"]), "--out", str(out), "-q"]
    if case == "an unwritable folder":
        with unwritable(out):
            assert main(argv) == 2
        assert list(out.iterdir()) == []
    else:
        assert main(argv) == 2
    _one_line_error(capsys, expect)


def test_non_utf8_image_path(files, tmp_path, capsys):
    """An image path with a byte that is not UTF-8 used to crash OpenCV's imread (rc 139)."""
    base = os.fsencode(tmp_path)
    rgb = os.fsdecode(os.path.join(base, b"rgb\xff.png"))
    shutil.copy(files["--rgb"], rgb)
    out = os.fsdecode(os.path.join(base, b"out\xfe"))
    assert main(_single(files, out, **{"--rgb": rgb})) == 0
    record = json.loads(open(os.path.join(out, "result.json")).read())
    assert record["pose_status"] == "ok" and record["rgb"] == rgb
    assert json.loads(open(os.path.join(out, "defects.json")).read())["images"][0]["file_name"] == "rgb\ufffd.png"


def test_truncated_png_prints_only_the_error(files, tmp_path, capfd):
    cut = tmp_path / "cut.png"
    cut.write_bytes(files["--rgb"].read_bytes()[:20000])
    assert main(_single(files, tmp_path / "o", **{"--rgb": cut})) == 2
    err = capfd.readouterr().err
    assert "libpng" not in err and err.count("\n") == 1 and "cut.png: truncated PNG" in " ".join(err.split())


def test_deep_defects_file_in_evaluate(files, tmp_path, capsys):
    pred = tmp_path / "pred"
    shutil.copytree(files["pred"], pred)
    (pred / "scenes" / "000004" / "defects.json").write_text(DEEP)
    assert main(["evaluate", "--dataset", str(files["ds"]), "--predictions", str(pred), "-q"]) == 2
    _one_line_error(capsys, "defects.json: (file): expected a readable JSON file, got: JSON nested too deep")
