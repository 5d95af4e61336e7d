"""``twinspect serve`` on bad options: one line on stderr, exit code 2, before anything starts."""

import pytest

from twinspect.cli import main


def test_missing_file_is_one_line(station_data, tmp_path, capsys):
    rc = main(["serve", "--model", str(tmp_path / "nope.json"), "--camera", str(station_data["camera"]),
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--model" in err and "nope.json: file not found" in err and "Traceback" not in err


def test_port_in_use_is_one_line(station_data, tmp_path, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        rc = main(["serve", "--model", str(station_data["model"]), "--camera", str(station_data["camera"]),
                   "--out", str(tmp_path / "o"), "--port", str(port)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and f"cannot listen on 127.0.0.1:{port}" in err


@pytest.mark.slow
def test_worker_that_cannot_start_stops_the_service(station_data, tmp_path, capsys):
    rc = main(["serve", "--model", str(station_data["model"]), "--camera", str(station_data["camera"]),
               "--out", str(tmp_path / "o"), "--port", "0", "--detector", f"onnx:{tmp_path / 'missing.onnx'}"])
    err = " ".join(capsys.readouterr().err.split())
    assert rc == 2 and "worker 0 could not start" in err and "missing.onnx" in err, err
