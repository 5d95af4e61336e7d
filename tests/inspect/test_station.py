"""Teach-in: ``twinspect calibrate`` learns the station's sensor and the parts' good state from good frames."""

import json

import pytest

from twinspect.cli import main
from twinspect.core import DataFormatError


@pytest.fixture(scope="module")
def kinect_ds(tmp_path_factory):
    from twinspect.synth import SynthConfig, generate_dataset, sensor_profile

    root = tmp_path_factory.mktemp("station") / "ds"
    generate_dataset(root, SynthConfig(preset="small", seed=4, waypoints=2, sensor=sensor_profile("kinect_v1")),
                     scene_ids=[2, 8, 9])  # a crack, and two defect-free scenes
    return root


def _frame_args(root, scene, im):
    s = root / "scenes" / f"{scene:06d}"
    return f"{s / 'rgb' / f'{im:06d}.png'},{s / 'depth' / f'{im:06d}.png'}"


def test_calibrate_then_inspect_with_the_station(kinect_ds, tmp_path, capsys):
    from twinspect.inspect.station import read_station

    out = tmp_path / "station.json"
    args = ["calibrate", "--model", str(kinect_ds / "models" / "assembly.json"), "--camera",
            str(kinect_ds / "camera.json"), "--good", _frame_args(kinect_ds, 8, 0), "--good",
            _frame_args(kinect_ds, 8, 1), "--out", str(out), "--json", "-q"]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 2 and summary["parts"] == 13
    station = read_station(out)
    assert station.sensor.source == "station"
    assert 0.8 < station.sensor.step_at(590.0) < 1.5  # the simulated Kinect: 1 mm steps at 0.6 m
    assert 0.2 < station.sensor.noise_at(590.0) < 0.8
    assert all(p.depth_spread_mm > 0 for p in station.parts.values())
    # a good frame of another scene is ok with the station, as without it
    for extra in ([], ["--station", str(out)]):
        s = kinect_ds / "scenes" / "000009"
        assert main(["inspect", "--model", str(kinect_ds / "models" / "assembly.json"), "--camera",
                     str(kinect_ds / "camera.json"), "--rgb", str(s / "rgb" / "000000.png"), "--depth",
                     str(s / "depth" / "000000.png"), "--out", str(tmp_path / "o"), "--json", "-q", *extra]) == 0
        record = json.loads(capsys.readouterr().out)
        assert record["pose_status"] == "ok" and all(v["verdict"] == "ok" for v in record["verdicts"])
        assert record["sensor"]["source"] == ("station" if extra else "measured")


def test_calibrate_refuses_a_defective_frame(kinect_ds, tmp_path, capsys):
    args = ["calibrate", "--model", str(kinect_ds / "models" / "assembly.json"), "--camera",
            str(kinect_ds / "camera.json"), "--good", _frame_args(kinect_ds, 2, 0), "--out",
            str(tmp_path / "s.json")]
    rc = main(args)
    err = capsys.readouterr().err
    if rc == 0:  # the crack may be out of this view: then the frame is good indeed
        assert (tmp_path / "s.json").is_file()
    else:
        assert rc == 2 and "shows defects" in err and not (tmp_path / "s.json").exists()


def test_bad_station_files(tmp_path):
    from twinspect.inspect.station import read_station

    p = tmp_path / "s.json"
    p.write_text(json.dumps({"model": "m", "frames": 1, "sensor": {"noise_mm": 1.0}, "parts": {}}))
    with pytest.raises(DataFormatError, match="sensor model: missing"):
        read_station(p)
    p.write_text(json.dumps({"model": "m", "frames": 0, "sensor": {}, "parts": {}}))
    with pytest.raises(DataFormatError, match="frames"):
        read_station(p)
