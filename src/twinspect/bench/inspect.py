"""``bench inspect``: per-stage timings of the whole pipeline on a small synthetic set, and its peak memory.

Each scene's views go through :meth:`~twinspect.inspect.Inspector.inspect_views` as ``inspect --dataset`` runs
them: the first view's pose is estimated from scratch, the later views start from it carried through the
recorded camera poses. The stage timings of every frame (:attr:`InspectionResult.timings_ms`) are summarised per
kind of frame: ``first`` (pose from scratch: a scene's first view, or a carried view that fell back to it) and
``carried``. The dataset is generated in a child process (so that the generator's memory stays out of this
process's peak resident memory) when none is given.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from twinspect.core.errors import ConfigError, DataFormatError

__all__ = ["bench_inspect", "plot_inspect_bench", "STAGES"]

log = logging.getLogger(__name__)

STAGES = ("detect", "initial_pose", "refine", "render", "local_fit", "compare_and_judge", "other", "total")
"""The stages of :attr:`InspectionResult.timings_ms`, in pipeline order (others the pipeline reports follow);
``other`` is the frame's total less its stages (sensor measurement, bookkeeping)."""


def _rss_mb() -> float:
    import psutil

    return float(psutil.Process().memory_info().rss / 2**20)


def _peak_rss_mb() -> float:
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)  # Linux: KiB


def _generate(out: str, scenes: int, waypoints: int, seed: int) -> None:
    from twinspect.synth import SynthConfig, generate_dataset

    generate_dataset(out, SynthConfig(preset="small", seed=seed, waypoints=waypoints), scene_ids=list(range(scenes)))


def _generate_in_child(out: Path, scenes: int, waypoints: int, seed: int) -> None:
    """The small preset's first ``scenes`` scenes with ``waypoints`` views each, written by a spawned process."""
    proc = multiprocessing.get_context("spawn").Process(target=_generate, args=(str(out), scenes, waypoints, seed))
    proc.start()
    proc.join()
    if proc.exitcode != 0:
        raise DataFormatError(f"bench inspect: generating the synthetic set in {out} failed (exit code "
                              f"{proc.exitcode})")


def _scene_frames(scene_dir: Path, base) -> tuple[list, list]:
    """A scene's frames and world-to-camera poses, in image id order."""
    from twinspect.core.frame import RGBDFrame
    from twinspect.io.bop import image_path, read_scene_camera
    from twinspect.io.images import read_depth, read_rgb

    cams = read_scene_camera(scene_dir / "scene_camera.json", base.width, base.height)
    frames, w2c = [], []
    for k in sorted(cams):
        c = cams[k]
        frames.append(RGBDFrame(read_rgb(image_path(scene_dir, "rgb", k), c.intrinsics),
                                read_depth(image_path(scene_dir, "depth", k), c.depth_scale, c.intrinsics),
                                c.intrinsics))
        w2c.append(c.world_to_camera)
    return frames, w2c


def _stats(values: list[float]) -> dict[str, float | int]:
    a = np.asarray(values, np.float64)
    if a.size == 0:
        return {"n": 0}
    return {"median": round(float(np.median(a)), 3), "p95": round(float(np.percentile(a, 95)), 3),
            "mean": round(float(a.mean()), 3), "max": round(float(a.max()), 3), "n": int(a.size)}


def _with_other(timings: dict[str, float]) -> dict[str, float]:
    """The frame's stage timings plus ``other``: the total less the stages (never below 0)."""
    row = {k: float(v) for k, v in timings.items()}
    if "total" in row:
        row["other"] = max(row["total"] - sum(v for k, v in row.items() if k != "total"), 0.0)
    return row


def _summary(rows: list[dict[str, float]]) -> dict[str, Any]:
    """Per stage: median, p95, mean, max, n; and each stage's median as a share of the median total."""
    keys = [k for k in STAGES if any(k in r for r in rows)]
    keys += sorted({k for r in rows for k in r} - set(keys))
    stages = {k: _stats([r[k] for r in rows if k in r]) for k in keys}
    total = stages.get("total", {}).get("median")
    share = {k: round(float(s["median"]) / float(total), 3) for k, s in stages.items()
             if k != "total" and s.get("n") and total}
    return {"frames": len(rows), "stages_ms": stages, "share_of_total_median": share}


def bench_inspect(dataset: str | os.PathLike[str] | None = None, scenes: int | None = None, waypoints: int = 3,
                  seed: int = 5, progress: Callable[[str, int, int], None] | None = None, warmup: bool = True
                  ) -> dict[str, Any]:
    """Time every stage of the pipeline on every frame of a small dataset; report medians, p95 and peak RSS.

    Parameters
    ----------
    dataset : path, optional
        A BOP-layout dataset (``twinspect synth``); its ``models/assembly.json`` is the twin. Default: the small
        preset's first ``scenes`` scenes with ``waypoints`` views, made for the run in a temporary folder.
    scenes : int, optional
        At most this many scenes (default: 3 when generated, all of a given dataset).
    waypoints : int
        Views per generated scene (one first frame, ``waypoints - 1`` carried).
    seed : int
        Seed of the generated set.
    progress : callable, optional
        ``progress(label, done, total)``.
    warmup : bool
        Inspect the first frame once, untimed, before the timed run (``warmup_ms``): the first call of a process
        pays for lazy imports and the renderer's context, which a long ``inspect --dataset`` run pays once.

    Returns
    -------
    dict
        ``groups``: ``first`` / ``carried`` / ``all``, each ``{"frames", "stages_ms": {stage: {"median", "p95",
        "mean", "max", "n"}}, "share_of_total_median"}``; ``ratios`` (first / carried medians of the total and of
        each common stage); ``peak_rss_mb`` (this process's peak resident memory), ``rss_start_mb`` (before the
        twin was loaded), ``wall_s``, ``fallbacks`` (carried views estimated from scratch), ``pose_failed``.
    """
    if scenes is not None and scenes < 1:
        raise ConfigError(f"bench inspect: scenes must be >= 1, got {scenes}")
    if waypoints < 1:
        raise ConfigError(f"bench inspect: waypoints must be >= 1, got {waypoints}")
    with tempfile.TemporaryDirectory(prefix="twinspect-bench-inspect-") as tmp:
        if dataset is None:
            ds = Path(tmp) / "dataset"
            n = 3 if scenes is None else scenes
            if progress:
                progress("generate", 0, 1)
            _generate_in_child(ds, n, waypoints, seed)
            if progress:
                progress("generate", 1, 1)
        else:
            ds = Path(dataset)
        report = _run(ds, scenes, progress, warmup)
    report["dataset"] = str(dataset) if dataset is not None else (f"synthetic (small preset, seed {seed}, "
                                                                  f"{waypoints} views per scene)")
    return report


def _run(ds: Path, scenes: int | None, progress: Callable[[str, int, int], None] | None, warmup: bool
         ) -> dict[str, Any]:
    """Inspect the scenes of ``ds``, scene after scene, and summarise the stage timings."""
    from twinspect.cad import load_model
    from twinspect.inspect import Inspector
    from twinspect.io.bop import read_camera_json

    if not (ds / "camera.json").is_file() or not (ds / "models" / "assembly.json").is_file():
        raise DataFormatError(f"bench inspect: {ds} has no camera.json or models/assembly.json (expected a dataset "
                              f"written by 'twinspect synth')")
    base, _ = read_camera_json(ds / "camera.json")
    dirs = sorted(p for p in (ds / "scenes").glob("[0-9]*") if p.is_dir())[:scenes]
    if not dirs:
        raise DataFormatError(f"bench inspect: {ds / 'scenes'} holds no NNNNNN scene folder")
    rss_start = _rss_mb()
    groups: dict[str, list[dict[str, float]]] = {"first": [], "carried": []}
    fallbacks = failed = 0
    warmup_ms = None
    with Inspector(load_model(ds / "models" / "assembly.json")) as ins:
        if warmup:
            t0 = time.perf_counter()
            ins.inspect(_scene_frames(dirs[0], base)[0][0])
            warmup_ms = round((time.perf_counter() - t0) * 1000, 1)
        if progress:
            progress("inspect", 0, len(dirs))
        t0 = time.perf_counter()
        for i, d in enumerate(dirs):
            frames, w2c = _scene_frames(d, base)
            for k, res in enumerate(ins.inspect_views(frames, w2c)):
                first = res.pose_source != "carried"
                fallbacks += int(first and k > 0)
                failed += int(res.pose is None)
                groups["first" if first else "carried"].append(_with_other(res.timings_ms))
            if progress:
                progress("inspect", i + 1, len(dirs))
    wall = time.perf_counter() - t0
    out = {name: _summary(rows) for name, rows in groups.items()}
    out["all"] = _summary(groups["first"] + groups["carried"])
    ratios: dict[str, float] = {}
    for k, s in out["first"]["stages_ms"].items():
        c = out["carried"]["stages_ms"].get(k, {})
        if s.get("n") and c.get("n") and float(c["median"]) > 0:
            ratios[f"first_over_carried_{k}"] = round(float(s["median"]) / float(c["median"]), 3)
    return {"benchmark": "inspect", "scenes": len(dirs), "frames": out["all"]["frames"],
            "resolution": f"{base.width}x{base.height}", "groups": out, "ratios": ratios,
            "fallbacks": fallbacks, "pose_failed": failed, "wall_s": round(wall, 2), "warmup_ms": warmup_ms,
            "frames_per_s": round(out["all"]["frames"] / wall, 3) if wall > 0 else None,
            "rss_start_mb": round(rss_start, 1), "peak_rss_mb": round(_peak_rss_mb(), 1),
            "cpus": os.cpu_count(), "load_average_end": [round(x, 2) for x in os.getloadavg()]}


def plot_inspect_bench(report: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Stacked bars of the median stage times of first and carried frames (PNG, written atomically)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twinspect.io.atomic import atomic_write_bytes

    names = [g for g in ("first", "carried") if report["groups"][g]["frames"]]
    stages = [k for k in report["groups"]["all"]["stages_ms"] if k != "total"]
    fig, ax = plt.subplots(figsize=(6.5, 4.2), dpi=110)
    bottom = np.zeros(len(names))
    for j, k in enumerate(stages):
        v = np.array([float(report["groups"][g]["stages_ms"].get(k, {}).get("median", 0.0)) for g in names])
        ax.bar(names, v, bottom=bottom, label=k, color=f"C{j}")
        bottom += v
    for x, g in enumerate(names):
        t = report["groups"][g]["stages_ms"]["total"]
        ax.text(x, bottom[x], f"total {t['median']:.0f} ms (p95 {t['p95']:.0f}), n={t['n']}", ha="center",
                va="bottom", fontsize=8)
    r = report["ratios"].get("first_over_carried_total")
    ax.set_ylabel("ms per frame (median per stage)")
    ax.set_title(f"pipeline stages, {report['frames']} frames {report['resolution']}; peak RSS "
                 f"{report['peak_rss_mb']:.0f} MB" + (f"; first / carried {r}x" if r else ""), fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
