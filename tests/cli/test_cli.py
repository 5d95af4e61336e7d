"""The command line: one-line errors with exit code 2 on bad input; single-frame inspect writes its outputs."""

import json

import numpy as np
import pytest

from twinspect.cli import main


@pytest.fixture(scope="module")
def frame_files(tmp_path_factory):
    from twinspect.io import write_camera_json
    from twinspect.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("cli") / "ds"
    generate_dataset(root, SynthConfig(preset="small", seed=2, waypoints=1), scene_ids=[8])
    scene = root / "scenes" / "000008"
    from twinspect.io import read_camera_json

    intr, _ = read_camera_json(root / "camera.json")
    write_camera_json(root / "camera_noscale.json", intr, 1.0)
    data = json.loads((root / "camera_noscale.json").read_text())
    del data["depth_scale"]
    (root / "camera_noscale.json").write_text(json.dumps(data))
    return {"model": root / "models" / "assembly.json", "camera": root / "camera.json",
            "camera_noscale": root / "camera_noscale.json", "rgb": scene / "rgb" / "000000.png",
            "depth": scene / "depth" / "000000.png", "root": root}


def _args(f, out, **over):
    a = {"--model": f["model"], "--camera": f["camera"], "--rgb": f["rgb"], "--depth": f["depth"], "--out": out}
    a.update(over)
    return [x for k, v in a.items() for x in (k, str(v))]


def test_inspect_single_frame(frame_files, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["inspect", *_args(frame_files, out), "--json", "-q"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["pose_status"] == "ok" and len(record["verdicts"]) == 13
    assert all(v["verdict"] == "ok" for v in record["verdicts"]), record["verdicts"]
    for name in ("result.json", "defects.json", "frame_overlay.png", "frame_depth_dev.png", "frame_color_dev.png"):
        assert (out / name).is_file(), name


def test_inspect_window_max_pixels(frame_files, tmp_path, capsys):
    """``--window-max-pixels`` reaches the inspector's config; a VGA window is below the default and judged on
    every pixel (the stride in the record); a negative budget, or one so small that the parts would get too few
    pixels, is a one-line error. (The coarser grid itself: ``tests/inspect/test_decimated_window.py``.)"""
    from twinspect.cli.inspect_cmd import build_inspector

    with build_inspector(frame_files["model"], None, "plane", "moderngl", window_max_pixels=150_000) as ins:
        assert ins.config.window_max_pixels == 150_000
    out = tmp_path / "out"
    assert main(["inspect", *_args(frame_files, out), "--window-max-pixels", "0", "--json", "-q"]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["pose_status"] == "ok" and record["window_stride"] == 1
    assert all(v["verdict"] == "ok" for v in record["verdicts"]), record["verdicts"]
    assert main(["inspect", *_args(frame_files, tmp_path / "bad"), "--window-max-pixels", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--window-max-pixels must be >= 0" in " ".join(err.split()) and "Traceback" not in err
    assert main(["inspect", *_args(frame_files, tmp_path / "bad"), "--window-max-pixels", "20000"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "must be 0 (every pixel) or at least 100,000, got 20,000" in err and "Traceback" not in err


def test_inspect_ignore_box(frame_files, tmp_path, capsys):
    """A don't-care box over the whole motor leaves nothing to judge: every part is unknown, none a defect."""
    out = tmp_path / "out"
    args = [*_args(frame_files, out), "--ignore-box", "-200,-200,-50,200,200,100", "--json", "-q"]
    assert main(["inspect", *args]) == 0
    record = json.loads(capsys.readouterr().out)
    assert record["pose_status"] == "ok" and record["ignored_px"] > 1000
    assert record["thresholds"]["silhouette_band_px"] == 0
    assert all(v["verdict"] == "unknown" for v in record["verdicts"]), record["verdicts"]


@pytest.mark.parametrize("case", ["missing", "size", "scale", "unit", "ignore_format", "ignore_order"])
def test_bad_cli_input_is_one_line_exit_2(frame_files, tmp_path, capsys, case):
    import cv2

    f = dict(frame_files)
    if case == "missing":
        args = _args(f, tmp_path / "o", **{"--rgb": tmp_path / "nope.png"})
        expect = "nope.png"
    elif case == "size":
        small = tmp_path / "small_depth.png"
        cv2.imwrite(str(small), np.full((100, 120), 4000, np.uint16))
        args = _args(f, tmp_path / "o", **{"--depth": small})
        expect = "120x100 px but the camera is 640x480"
    elif case == "scale":
        args = _args(f, tmp_path / "o", **{"--camera": f["camera_noscale"]})
        expect = "unknown depth scale"
    elif case == "ignore_format":
        args = [*_args(f, tmp_path / "o"), "--ignore-box", "1,2,3"]
        expect = "expected 6 comma-separated numbers"
    elif case == "ignore_order":
        args = [*_args(f, tmp_path / "o"), "--ignore-box", "0,0,0,1,-1,1"]
        expect = "must be below max_mm"
    else:
        args = ["bench", "render", "--mesh", str(f["rgb"]), "--mesh-unit", "feet", "--frames", "1"]
        expect = "unknown unit 'feet'"
    assert main(["inspect", *args] if case != "unit" else args) == 2
    err = capsys.readouterr().err.strip()
    assert expect in " ".join(err.split()), err
    assert "Traceback" not in err
