"""Scenes on Ray workers: the same outputs as a local run, also on a 2-node cluster that loses a worker mid-run."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest

from twinspect.core import ConfigError
from twinspect.distributed import check_executor

ray = pytest.importorskip("ray", reason="the distributed extra (ray) is not installed")

TIMING_KEYS = ("timings_ms", "peak_rss_mb")


def _normal(path: Path, root: Path):
    rel = path.relative_to(root)
    if rel.parent.name == "results" and path.suffix == ".json":
        return {k: v for k, v in json.loads(path.read_text()).items() if k not in TIMING_KEYS}
    if rel == Path("manifest.json"):
        d = json.loads(path.read_text())
        for unit in d["units"].values():  # result files carry timings: their checksums differ between runs
            unit["files"] = {f: (s if "/results/" not in f else "-") for f, s in unit["files"].items()}
        return d
    return path.read_bytes()


def same_outputs(a: Path, b: Path) -> list[str]:
    fa = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    fb = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert fa == fb
    return [str(f) for f in fa if _normal(a / f, a) != _normal(b / f, b)]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from twinspect.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("ray")
    generate_dataset(root / "ds", SynthConfig(preset="small", seed=5, waypoints=2), scene_ids=[0, 4, 5, 6, 8])
    return root


@pytest.fixture(scope="module")
def cluster():
    from ray.cluster_utils import Cluster

    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    c.add_node(num_cpus=1)
    c.wait_for_nodes()
    ray.init(address=c.address, log_to_driver=False, configure_logging=False)
    yield c
    ray.shutdown()
    c.shutdown()


def _inspect(ds: Path, out: Path, executor: str, progress=None) -> dict:
    from twinspect.cad import load_model
    from twinspect.inspect import Inspector
    from twinspect.inspect.dataset import inspect_dataset

    with Inspector(load_model(ds / "models" / "assembly.json")) as ins:
        return inspect_dataset(ds, out, ins, images=False, executor=executor, workers=2, progress=progress)


def _worker_pids() -> list[int]:
    import psutil

    pids = []
    for p in psutil.process_iter(["pid", "cmdline"]):
        cmd = " ".join(p.info["cmdline"] or [])
        if cmd.startswith("ray::_Worker"):
            pids.append(p.info["pid"])
    return pids


@pytest.mark.slow
def test_ray_synth_and_inspect_match_local_and_survive_a_killed_worker(tiny, cluster):
    from twinspect.synth import SynthConfig, generate_dataset

    ds = tiny / "ds"
    generate_dataset(tiny / "ds_ray", SynthConfig(preset="small", seed=5, waypoints=2), scene_ids=[0, 4, 5, 6, 8],
                     executor="ray", workers=2)
    assert same_outputs(ds, tiny / "ds_ray") == []
    local = _inspect(ds, tiny / "local", "local")
    assert _inspect(ds, tiny / "ray", "ray")["inspected"] == local["inspected"] == 5
    assert same_outputs(tiny / "local", tiny / "ray") == []

    killed: list[int] = []

    def kill_one(label, done, total):
        if done == 1 and not killed:
            pids = _worker_pids()
            assert pids, "no Ray worker process found"
            os.kill(pids[0], signal.SIGKILL)
            killed.append(pids[0])

    info = _inspect(ds, tiny / "ray_killed", "ray", kill_one)
    assert killed and info["inspected"] == 5
    assert same_outputs(tiny / "local", tiny / "ray_killed") == []
    assert not list((tiny / "ray_killed").rglob(".*.tmp"))


def test_bad_executor_settings():
    with pytest.raises(ConfigError, match="executor must be one of local, ray"):
        check_executor("dask", 2)
    with pytest.raises(ConfigError, match="workers must be an integer >= 1"):
        check_executor("ray", 0)


@pytest.mark.slow
def test_a_bad_scene_on_a_worker_is_the_same_error_as_here(tiny, cluster):
    import shutil

    from twinspect.core import DataFormatError

    ds = tiny / "ds_bad"
    shutil.copytree(tiny / "ds", ds)
    (ds / "scenes" / "000004" / "depth" / "000001.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"broken" * 10)
    with pytest.raises(DataFormatError, match="000001.png"):
        _inspect(ds, tiny / "bad_out", "ray")
