"""``twinspect bench serve``: what the station service adds to an inspection, and its throughput.

Latency: the same VGA frames, one at a time, inspected in this process (``Inspector.inspect`` on the decoded
frame) and posted to ``twinspect serve`` (one worker; the PNGs as stored, decoded by the service), interleaved in
one run so that the machine's drift hits both alike. Before each post the service is idle (the images of the
previous frame written): the latency of a frame, not of a queue. What the service adds is measured per request,
as the answer's wall time at the client minus the pipeline's own time inside the worker (HTTP, upload, decoding,
hand-over to the worker, storing the answer); the difference of the two medians is given beside it, and the
decoding time and the CPU time of the service's main process during the posts (HTTP, upload, hand-over, store;
in clock ticks of 10 ms, averaged), a reading that the machine's load does not stretch.

Throughput: ``clients`` threads post the frames as fast as they are answered, to a service with 1 and with 2
workers (images written as in production).
"""

from __future__ import annotations

import os
import statistics
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from twinspect.serve.errors import ServeError

__all__ = ["bench_serve"]


@dataclass
class _Frame:
    name: str
    rgb: bytes
    depth: bytes
    decoded: Any  # RGBDFrame
    pose: Any  # the ground-truth Pose or None


def _stats(values: list[float]) -> dict[str, float | int]:
    a = np.asarray(values, float)
    if a.size == 0:
        return {"n": 0}
    return {"median": round(float(np.median(a)), 2), "p95": round(float(np.percentile(a, 95)), 2),
            "mean": round(float(a.mean()), 2), "min": round(float(a.min()), 2), "n": int(a.size)}


def _frames(dataset: Path, n: int) -> list[_Frame]:
    from twinspect.core.frame import RGBDFrame
    from twinspect.io.bop import image_path, read_camera_json, read_scene_camera, read_scene_gt
    from twinspect.io.images import decode_depth, decode_rgb

    base, _ = read_camera_json(dataset / "camera.json")
    out: list[_Frame] = []
    for scene in sorted(p for p in (dataset / "scenes").glob("[0-9]*") if p.is_dir()):
        cams = read_scene_camera(scene / "scene_camera.json", base.width, base.height)
        gt = read_scene_gt(scene / "scene_gt.json") if (scene / "scene_gt.json").is_file() else {}
        for k in sorted(cams):
            rgb, depth = image_path(scene, "rgb", k).read_bytes(), image_path(scene, "depth", k).read_bytes()
            cam = cams[k]
            frame = RGBDFrame(decode_rgb(rgb, cam.intrinsics), decode_depth(depth, cam.depth_scale, cam.intrinsics),
                              cam.intrinsics)
            out.append(_Frame(f"{scene.name}/{k:06d}", rgb, depth, frame, gt[k][0].pose if gt.get(k) else None))
            if len(out) >= n:
                return out
    return out


def _pose_field(f: _Frame, pose: str) -> dict[str, str]:
    import json

    if pose != "given" or f.pose is None:
        return {}
    return {"pose": json.dumps({"R": f.pose.R.reshape(-1).tolist(), "t_mm": f.pose.t_mm.tolist()})}


def _latency(frames: list[_Frame], ins: Any, svc: Any, pose: str, repeats: int, progress: Callable | None
             ) -> dict[str, Any]:
    """Interleaved: each frame in process and through the service, the order alternating."""
    import psutil

    client = svc.client()
    local, remote, added, decode, same = [], [], [], [], 0
    total = len(frames) * repeats
    main = psutil.Process(svc.pid)
    main_cpu = 0.0
    try:
        for i in range(total):
            f = frames[i % len(frames)]
            initial = f.pose if pose == "given" else None
            for step in ((0, 1) if i % 2 == 0 else (1, 0)):
                svc.wait_idle()  # neither run shares the machine with the service writing the last frame's images
                if step == 0:
                    t0 = time.perf_counter()
                    res = ins.inspect(f.decoded, initial_pose=initial)
                    local.append((time.perf_counter() - t0) * 1000)
                    mine = [v.verdict for v in res.verdicts]
                else:
                    body_fields = {"frame_id": uuid.uuid4().hex, **_pose_field(f, pose)}
                    cpu0 = sum(main.cpu_times()[:2])
                    t0 = time.perf_counter()
                    status, _, answer = client.post_frame(f.rgb, f.depth, **body_fields)
                    wall = (time.perf_counter() - t0) * 1000
                    main_cpu += sum(main.cpu_times()[:2]) - cpu0
                    if status != 200:
                        raise ServeError(f"bench serve: POST /inspect answered {status}, expected 200: {answer}", 500)
                    remote.append(wall)
                    added.append(wall - float(answer["timings_ms"]["total"]))
                    decode.append(float(answer["service_ms"]["decode"]))
                    theirs = [v["verdict"] for v in answer["verdicts"]]
            same += mine == theirs
            if progress:
                progress("latency", i + 1, total)
    finally:
        client.close()
    return {"inprocess_ms": _stats(local), "service_ms": _stats(remote), "added_ms": _stats(added),
            "decode_ms": _stats(decode), "service_process_cpu_ms_per_frame": round(main_cpu * 1000 / total, 2),
            "median_difference_ms": round(statistics.median(remote) - statistics.median(local), 2),
            "same_verdicts": f"{same} of {total}"}


def _throughput(frames: list[_Frame], svc: Any, clients: int, per_client: int, pose: str) -> dict[str, Any]:
    lat: list[float] = []
    codes: dict[int, int] = {}
    lock = threading.Lock()

    def run(c: int) -> None:
        client = svc.client()
        try:
            for j in range(per_client):
                f = frames[(c * per_client + j) % len(frames)]
                t0 = time.perf_counter()
                status, _, _ = client.post_frame(f.rgb, f.depth, frame_id=uuid.uuid4().hex, **_pose_field(f, pose))
                with lock:
                    lat.append((time.perf_counter() - t0) * 1000)
                    codes[status] = codes.get(status, 0) + 1
        finally:
            client.close()

    svc.wait_idle()
    threads = [threading.Thread(target=run, args=(c,)) for c in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    n_ok = codes.get(200, 0)
    return {"clients": clients, "frames": clients * per_client, "wall_s": round(wall, 2),
            "frames_per_s": round(n_ok / wall, 3), "latency_ms": _stats(lat), "status_codes": codes}


def _dataset(dataset: Path | None, root: Path, n: int, progress: Callable | None) -> Path:
    if dataset is not None:
        return dataset
    from twinspect.synth import SynthConfig, generate_dataset

    ds = root / "dataset"
    generate_dataset(ds, SynthConfig(preset="small", seed=11, waypoints=5), scene_ids=list(range(max(1, -(-n // 5)))),
                     progress=progress)
    return ds


def bench_serve(dataset: str | os.PathLike[str] | None = None, frames: int = 20, repeats: int = 1,
                workers: tuple[int, ...] = (1, 2), clients: int = 4, per_client: int = 6, pose: str = "global",
                progress: Callable | None = None, fsync: bool = False) -> dict[str, Any]:
    """Latency of ``POST /inspect`` against the in-process ``Inspector.inspect`` and throughput per worker count.

    Parameters
    ----------
    dataset : path, optional
        A BOP-layout dataset (default: a synthetic VGA one made for the run, ``frames / 5`` scenes of 5 views).
    frames : int
        Frames of the latency run (each posted ``repeats`` times, each time under a new frame id).
    workers : tuple of int
        Worker counts of the throughput runs.
    clients, per_client : int
        Concurrent clients of the throughput runs and the frames each posts.
    pose : {"global", "given"}
        ``global``: the service estimates the pose (as a station without a robot pose); ``given``: the
        ground-truth pose is sent as the ``pose`` field (as a robot or an external estimator would).
    fsync : bool
        Start the services with ``--fsync`` (every commit waits for the disk).
    """
    from twinspect.cad import load_model
    from twinspect.inspect import Inspector
    from twinspect.serve.client import ServiceProcess

    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="twinspect-bench-serve-") as tmp:
        root = Path(tmp)
        ds = _dataset(None if dataset is None else Path(dataset), root, frames, progress)
        sample = _frames(ds, frames)
        model_path = ds / "models" / "assembly.json"
        args = ["--model", str(model_path), "--camera", str(ds / "camera.json"), "--fsync" if fsync else "--no-fsync"]
        report: dict[str, Any] = {"dataset": str(dataset) if dataset else "synthetic (small preset, VGA)",
                                  "frames": len(sample), "repeats": repeats, "pose": pose,
                                  "resolution": f"{sample[0].decoded.intrinsics.width}x"
                                                f"{sample[0].decoded.intrinsics.height}",
                                  "cpus": os.cpu_count(), "fsync": fsync}
        with Inspector(load_model(model_path)) as ins, \
                ServiceProcess([*args, "--out", str(root / "lat"), "--workers", "1"]) as svc:
            report["latency"] = _latency(sample, ins, svc, pose, repeats, progress)
        report["throughput"] = {}
        for n in workers:
            with ServiceProcess([*args, "--out", str(root / f"tp{n}"), "--workers", str(n),
                                 "--queue", str(clients)]) as svc:
                report["throughput"][f"{n}_workers"] = _throughput(sample, svc, clients, per_client, pose)
                if progress:
                    progress("throughput", list(workers).index(n) + 1, len(workers))
    report["load_average"] = {"start": [round(x, 2) for x in load0], "end": [round(x, 2) for x in os.getloadavg()]}
    return report
