"""Render-engine benchmark (the paper's Fig. 4): init, render and write time and memory per engine."""

from __future__ import annotations

import logging
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.pose import Pose

__all__ = ["bench_render", "default_benchmark_model", "random_view_poses", "plot_render_bench"]

log = logging.getLogger(__name__)

APE_RELATIVE = Path("shared") / "data" / "lmo" / "models" / "obj_000001.ply"


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


def default_benchmark_model() -> tuple[TwinModel, str]:
    """The LINEMOD ape (``../shared/data/lmo``) when present, else a built-in coloured mesh of similar size."""
    from twinspect.cad.loaders import load_mesh

    roots = [Path.cwd().parent, Path(__file__).resolve().parents[4]]
    for root in roots:
        p = root / APE_RELATIVE
        if p.is_file():
            return load_mesh(p, unit="mm", name="lm_ape"), str(p.resolve())
    return builtin_mesh(), "builtin:icosphere"


def builtin_mesh(radius_mm: float = 45.0, subdivisions: int = 4) -> TwinModel:
    """A 5k-triangle coloured, bumpy sphere (about the ape's size) for when no real mesh is around."""
    import trimesh

    from twinspect.cad.model import Part

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius_mm)
    v = np.asarray(m.vertices)
    v = v * (1 + 0.15 * np.sin(3 * v[:, :1] / radius_mm) * np.cos(2 * v[:, 1:2] / radius_mm))
    col = np.clip(127 + 120 * v / radius_mm, 0, 255).astype(np.uint8)
    return TwinModel(v, m.faces, col, np.zeros(len(m.faces), np.int16), (Part(0, "builtin", "builtin", (127,) * 3),),
                     name="builtin")


def random_view_poses(model: TwinModel, intrinsics: CameraIntrinsics, n: int, seed: int = 0,
                      fill: float = 0.35) -> list[Pose]:
    """Random rotations, the model centred anywhere in view at a distance where it spans ``fill`` of the height."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    centre = model.bounds_mm.mean(0)
    z = intrinsics.fy * model.diameter_mm / (fill * intrinsics.height)
    poses = []
    for R in Rotation.random(n, random_state=rng).as_matrix():
        u = rng.uniform(0.3, 0.7) * intrinsics.width
        v = rng.uniform(0.3, 0.7) * intrinsics.height
        target = np.array([(u - intrinsics.cx) / intrinsics.fx * z, (v - intrinsics.cy) / intrinsics.fy * z, z])
        poses.append(Pose(R, target - R @ centre))
    return poses


def _camera_for(width: int, height: int) -> CameraIntrinsics:
    f = 1.15 * width if width / height < 1.5 else 0.9 * width  # ~ Kinect VGA and a 2 MP industrial lens
    return CameraIntrinsics(f, f, (width - 1) / 2, (height - 1) / 2, width, height)


def bench_render(
    model: TwinModel | None = None,
    model_name: str | None = None,
    sizes: list[tuple[int, int]] | None = None,
    frames: int = 50,
    engines: list[str] | None = None,
    seed: int = 0,
    progress=None,
) -> dict:
    """Time every available engine on the same random poses, interleaved.

    Returns
    -------
    dict
        ``{"model": ..., "n_faces": ..., "results": [{"engine", "width", "height", "init_s",
        "render_ms_median", "render_ms_p90", "write_ms_median", "rss_delta_mb"}...], "peak_rss_mb"}``.
        ``rss_delta_mb`` is the resident memory the engine added (context, upload, buffers) in this process.
    """
    from twinspect.render.base import available_backends, create_renderer

    if model is None:
        model, model_name = default_benchmark_model()
    sizes = sizes or [(640, 480), (1920, 1080)]
    engines = engines or available_backends()
    renderers, init_s, rss_delta = {}, {}, {}
    w0, h0 = sizes[0]
    cam0 = _camera_for(w0, h0)
    pose0 = random_view_poses(model, cam0, 1, seed=seed + 1)[0]
    for e in engines:
        # init = construction + upload + the first frame (some engines create their context lazily)
        before = _rss_mb()
        t0 = time.perf_counter()
        renderers[e] = create_renderer(model, e)
        renderers[e].render(pose0, cam0)
        init_s[e] = time.perf_counter() - t0
        rss_delta[e] = _rss_mb() - before
    results = []
    with tempfile.TemporaryDirectory(prefix="twinspect-bench-") as tmp:
        for w, h in sizes:
            results += _time_size(model, renderers, engines, w, h, frames, seed, Path(tmp), init_s, rss_delta,
                                  progress)
    for r in renderers.values():
        r.close()
    by = {(r["engine"], r["width"]): r["render_ms_median"] for r in results}
    ratios = {}
    for w, _ in sizes:
        if ("moderngl", w) in by and ("pyrender", w) in by:
            ratios[f"pyrender_over_moderngl_{w}"] = round(by[("pyrender", w)] / by[("moderngl", w)], 2)
    return {
        "benchmark": "render",
        "model": model_name or model.name,
        "n_faces": model.n_faces,
        "engines": engines,
        "results": results,
        "speedup": ratios,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "cpu_count": os.cpu_count(),
    }


def _time_size(model: TwinModel, renderers: dict, engines: list[str], w: int, h: int, frames: int, seed: int,
               tmp: Path, init_s: dict, rss_delta: dict, progress) -> list[dict]:
    """One image size: every engine on the same poses, interleaved; a result row per engine."""
    from twinspect.io.images import write_depth, write_rgb

    cam = _camera_for(w, h)
    poses = random_view_poses(model, cam, frames, seed=seed)
    times: dict[str, list[float]] = {e: [] for e in engines}
    writes: dict[str, list[float]] = {e: [] for e in engines}
    covered: dict[str, list[int]] = {e: [] for e in engines}
    for e in engines:  # warm-up: first frame allocates buffers of this size
        before = _rss_mb()
        renderers[e].render(poses[0], cam)
        rss_delta[e] += _rss_mb() - before
    for i, pose in enumerate(poses):
        for e in engines:
            t0 = time.perf_counter()
            r = renderers[e].render(pose, cam)
            times[e].append(time.perf_counter() - t0)
            covered[e].append(int(r.mask.sum()))
            t0 = time.perf_counter()
            write_rgb(tmp / f"{e}_rgb.png", r.rgb)
            write_depth(tmp / f"{e}_depth.png", r.depth_mm, 0.1)
            writes[e].append(time.perf_counter() - t0)
        if progress is not None:
            progress(f"{w}x{h}", i + 1, len(poses))
    rows = []
    for e in engines:
        t = np.asarray(times[e]) * 1000
        rows.append({
            "engine": e, "width": w, "height": h, "frames": frames,
            "init_s": round(init_s[e], 4),
            "render_ms_median": round(float(np.median(t)), 3),
            "render_ms_p90": round(float(np.percentile(t, 90)), 3),
            "write_ms_median": round(float(np.median(writes[e]) * 1000), 3),
            "mean_object_px": round(float(np.mean(covered[e])), 1),
            "rss_delta_mb": round(rss_delta[e], 1),
        })
    return rows


def plot_render_bench(report: dict, path: str | os.PathLike[str]) -> Path:
    """Bar chart of render and write ms per engine and resolution (PNG, written atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twinspect.io.atomic import atomic_write_bytes

    res = report["results"]
    sizes = sorted({(r["width"], r["height"]) for r in res})
    engines = report["engines"]
    fig, axes = plt.subplots(1, len(sizes), figsize=(4.2 * len(sizes), 3.4), squeeze=False)
    for ax, (w, h) in zip(axes[0], sizes, strict=True):
        rows = [next(r for r in res if r["engine"] == e and r["width"] == w) for e in engines]
        x = np.arange(len(engines))
        ax.bar(x, [r["render_ms_median"] for r in rows], label="render", color="#3b7dd8")
        ax.bar(x, [r["write_ms_median"] for r in rows], bottom=[r["render_ms_median"] for r in rows],
               label="write PNGs", color="#f0a030")
        ax.set_xticks(x, engines)
        ax.set_title(f"{w}x{h}")
        ax.set_ylabel("ms per frame (median)")
        for xi, r in zip(x, rows, strict=True):
            ax.text(xi, r["render_ms_median"] / 2, f"{r['render_ms_median']:.1f}", ha="center", color="white",
                    fontsize=8)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"twin render, {report['model'].split('/')[-1]} ({report['n_faces']} triangles)", fontsize=10)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
