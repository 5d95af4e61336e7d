"""Fixtures of the station service tests: a 1-scene synthetic dataset (2 VGA views) and a running service."""

from __future__ import annotations

import json
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def station_data(tmp_path_factory):
    """Scene 5 of the small preset (a turned coil), two views: PNG bytes, poses and camera poses per view."""
    from twinspect.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("serve") / "ds"
    generate_dataset(root, SynthConfig(preset="small", seed=2, waypoints=2), scene_ids=[5])
    scene = root / "scenes" / "000005"
    gt = json.loads((scene / "scene_gt.json").read_text())
    cams = json.loads((scene / "scene_camera.json").read_text())
    views = []
    for k in (0, 1):
        views.append({
            "rgb": (scene / "rgb" / f"{k:06d}.png").read_bytes(),
            "depth": (scene / "depth" / f"{k:06d}.png").read_bytes(),
            "pose": json.dumps({"R": gt[str(k)][0]["cam_R_m2c"], "t_mm": gt[str(k)][0]["cam_t_m2c"]}),
            "w2c": json.dumps({"cam_R_w2c": cams[str(k)]["cam_R_w2c"], "cam_t_w2c": cams[str(k)]["cam_t_w2c"]}),
        })
    return {"root": root, "model": root / "models" / "assembly.json", "camera": root / "camera.json",
            "views": views}


def service_args(data: dict, out: Path, *extra: str) -> list[str]:
    return ["--model", str(data["model"]), "--camera", str(data["camera"]), "--out", str(out), *extra]


@pytest.fixture(scope="session")
def service(station_data, tmp_path_factory):
    """One service (1 worker, no queue beyond the worker: a second frame at once is refused) for the session."""
    from twinspect.serve.client import ServiceProcess

    out = tmp_path_factory.mktemp("store")
    with ServiceProcess(service_args(station_data, out, "--workers", "1", "--queue", "0"),
                        log=out / "service.log") as svc:
        svc.out = out
        yield svc
