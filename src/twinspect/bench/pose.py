"""Pose benchmark: ICP refinement from perturbed poses (the paper's Fig. 5) and initial pose from scratch.

The scenes come from :mod:`twinspect.synth.scenes` (the motor imaged by the camera simulator) and
:mod:`twinspect.synth.real` (the real LM-O frame).
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from twinspect.core.errors import ConfigError
from twinspect.core.pose import Pose
from twinspect.synth.real import lmo_scene
from twinspect.synth.scenes import MotorSceneSimulator

__all__ = ["perturb_pose", "bench_refine", "bench_initial", "plot_pose_bench", "ADD_THRESHOLDS_MM"]

log = logging.getLogger(__name__)

ADD_THRESHOLDS_MM = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0)


def perturb_pose(pose: Pose, max_rot_deg: float, max_trans_mm: float, rng: np.random.Generator) -> Pose:
    """``pose`` rotated about the model origin by a random axis and an angle uniform in [0, max_rot_deg], and
    translated along a random direction by a length uniform in [0, max_trans_mm]."""
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    Rd = Rotation.from_rotvec(axis * np.deg2rad(rng.uniform(0.0, max_rot_deg))).as_matrix()
    return Pose(Rd @ pose.R, pose.t_mm + direction * rng.uniform(0.0, max_trans_mm))


def _stats(values) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if not len(a):
        return {"mean": float("nan"), "median": float("nan"), "p90": float("nan")}
    return {"mean": float(a.mean()), "median": float(np.median(a)), "p90": float(np.percentile(a, 90))}


def bench_refine(
    scene: str = "synthetic",
    trials: int = 1000,
    max_rot_deg: float = 10.0,
    max_trans_mm: float = 10.0,
    frames: int = 10,
    seed: int = 0,
    config=None,
    lmo_root: str | Path | None = None,
    resolve_symmetry: bool = False,
    progress=None,
) -> dict:
    """Refine ``trials`` perturbed ground-truth poses by ICP; success rates at ADD thresholds (paper Fig. 5).

    Parameters
    ----------
    scene : {"synthetic", "lmo"}
        ``synthetic``: ``frames`` motor scenes (:func:`synthetic_scene`, seeds ``seed..seed+frames-1``), trials
        spread over them; ``lmo``: the can (obj 5) of LM-O scene 2 image 3 with its real depth.
    config : ICPConfig, optional
        Default: ``ICPConfig()`` (its scales and checks follow the sensor measured on each frame).
    resolve_symmetry : bool
        Sets ``ICPConfig.resolve_symmetry`` (colour check of the neighbouring symmetric twins).
    progress : callable, optional
        ``progress(label, done, total)``.

    Returns
    -------
    dict
        JSON-ready report; ``samples`` holds the per-trial ADD before/after (mm) for the histogram.
    """
    from dataclasses import replace

    from twinspect.evaluate.pose_metrics import add, rotation_error_deg, rotation_error_frobenius, translation_error_mm
    from twinspect.pose.refine import refine_pose
    from twinspect.pose.scores import rot_z
    from twinspect.render import create_renderer

    rng = np.random.default_rng(seed)
    model, items, config = _refine_scenes(scene, frames, seed, lmo_root, config)
    if resolve_symmetry:
        config = replace(config, resolve_symmetry=True)
    points = model.sample_points(4000, seed=0)
    n_sym = max(int(model.symmetry_order), 1)
    twins = [rot_z(k * 360.0 / n_sym) for k in range(n_sym)]
    rows = []
    with create_renderer(model) as renderer:
        for i in range(trials):
            frame, gt, box = items[i % len(items)]
            init = perturb_pose(gt, max_rot_deg, max_trans_mm, rng)
            res = refine_pose(frame, model, renderer, init, box=box, config=config)
            est = res.estimate
            rows.append((
                add(init, gt, points), add(est, gt, points),
                rotation_error_deg(init.R, gt.R), rotation_error_deg(est.R, gt.R),
                rotation_error_frobenius(init.R, gt.R), rotation_error_frobenius(est.R, gt.R),
                translation_error_mm(init.t_mm, gt.t_mm), translation_error_mm(est.t_mm, gt.t_mm),
                res.time_ms, min(add(est, Pose(gt.R @ T, gt.t_mm), points) for T in twins),
                res.failed, _reason_code(res.reason),
            ))
            if progress is not None:
                progress("refine", i + 1, trials)
    return _refine_report(rows, scene, model, len(items), trials, max_rot_deg, max_trans_mm, seed, n_sym, config)


def _refine_scenes(scene: str, frames: int, seed: int, lmo_root: str | Path | None, config):
    """The model, the (frame, ground truth, box) items and the ICP settings of a refinement benchmark."""
    from twinspect.pose.refine import ICPConfig

    if scene not in ("synthetic", "lmo"):
        raise ConfigError(f"scene must be 'synthetic' or 'lmo', got {scene!r}")
    if scene == "synthetic":
        with MotorSceneSimulator() as sim:
            scenes = [sim.scene(seed + i) for i in range(max(frames, 1))]
            return sim.model, [(s.frame, s.pose_gt, s.box) for s in scenes], config or ICPConfig()
    frame, model, gt, box = lmo_scene(lmo_root)
    return model, [(frame, gt, box)], config or ICPConfig()


def _refine_report(rows: list, scene: str, model, n_frames: int, trials: int, max_rot_deg: float,
                   max_trans_mm: float, seed: int, n_sym: int, config) -> dict:
    """The JSON report of :func:`bench_refine` from its per-trial rows."""
    from dataclasses import asdict

    from twinspect.evaluate.pose_metrics import success_rates

    a = np.array([r[:10] for r in rows], dtype=np.float64).reshape(-1, 10)
    failed = np.array([r[10] for r in rows], bool)
    reasons: dict[str, int] = {}
    for r in rows:
        if r[10]:
            reasons[r[11]] = reasons.get(r[11], 0) + 1
    add_after_ok = np.where(failed, np.nan, a[:, 1])
    return {
        "benchmark": "pose_refine",
        "scene": scene,
        "model": model.name,
        "diameter_mm": model.diameter_mm,
        "trials": trials,
        "frames": n_frames,
        "max_rot_deg": max_rot_deg,
        "max_trans_mm": max_trans_mm,
        "seed": seed,
        "thresholds_mm": list(ADD_THRESHOLDS_MM),
        "success_before": success_rates(a[:, 0], ADD_THRESHOLDS_MM),
        "success_after": success_rates(add_after_ok, ADD_THRESHOLDS_MM),
        # ADD up to the model's symmetry (min over its symmetric twins): geometry right, maybe the wrong coil
        "success_after_symmetric": success_rates(np.where(failed, np.nan, a[:, 9]), ADD_THRESHOLDS_MM),
        "symmetry_order": n_sym,
        "resolve_symmetry": bool(config.resolve_symmetry),
        "add_mm": {"before": _stats(a[:, 0]), "after": _stats(a[:, 1])},
        "rotation_error_deg": {"before": _stats(a[:, 2]), "after": _stats(a[:, 3])},
        "rotation_error_frobenius": {"before": _stats(a[:, 4]), "after": _stats(a[:, 5])},
        "translation_error_mm": {"before": _stats(a[:, 6]), "after": _stats(a[:, 7])},
        "refine_ms": _stats(a[:, 8]),
        "failed_fraction": float(failed.mean()) if len(failed) else 0.0,
        "failure_reasons": reasons,
        "icp_config": asdict(config),
        "samples": {"add_before_mm": np.round(a[:, 0], 5).tolist(), "add_after_mm": np.round(a[:, 1], 5).tolist()},
    }


def _reason_code(reason: str) -> str:
    """A short category of a refinement failure reason (for counting)."""
    for key, code in (("view", "left_view"), ("too few visible", "no_source"), ("fitness", "low_fitness"),
                      ("RMSE", "high_rmse"), ("not visible", "not_visible"), ("behind", "free_space_violation"),
                      ("agree", "low_support")):
        if key in reason:
            return code
    return "other" if reason else ""


def bench_initial(frames: int = 20, seed: int = 0, config=None, depth_noise_mm: float = 0.2, distractors: int = 2,
                  progress=None) -> dict:
    """Initial pose from scratch (plane detector + :func:`estimate_initial_pose`) on ``frames`` synthetic scenes.

    Success = not failed and ADD < 10 % of the diameter; ``success_symmetric`` also accepts a pose off by a
    multiple of 360 / symmetry_order about the model z axis (geometry right, coil wrong).
    """
    from twinspect.detect.plane import PlaneDetector
    from twinspect.evaluate.pose_metrics import add
    from twinspect.pose.initial import InitialPoseConfig, estimate_initial_pose
    from twinspect.pose.scores import rot_z as _rot_z
    from twinspect.render import create_renderer

    config = config or InitialPoseConfig()
    sim = MotorSceneSimulator()
    model = sim.model
    points = model.sample_points(4000, seed=0)
    limit = 0.1 * model.diameter_mm
    n = max(int(model.symmetry_order), 1)
    rows = []
    with sim, create_renderer(model) as renderer:
        detector = PlaneDetector(model)
        for i in range(frames):
            sc = sim.scene(seed + 1000 + i, depth_noise_mm=depth_noise_mm, distractors=distractors)
            t0 = time.perf_counter()
            dets = detector.detect(sc.frame)
            res = estimate_initial_pose(sc.frame, model, renderer, dets[0] if dets else None, config)
            dt = time.perf_counter() - t0
            if res.failed:
                rows.append((np.nan, np.nan, dt, res.method, res.reason))
            else:
                est, gt = res.pose, sc.pose_gt
                assert est is not None and gt is not None  # a pose when not failed; the scene has the object
                err = add(est, gt, points)
                esym = min(add(Pose(gt.R @ _rot_z(k * 360.0 / n), gt.t_mm), est, points) for k in range(n))
                rows.append((err, esym, dt, res.method, ""))
            if progress is not None:
                progress("initial pose", i + 1, frames)
    e = np.array([r[0] for r in rows], np.float64)
    es = np.array([r[1] for r in rows], np.float64)
    t = np.array([r[2] for r in rows], np.float64)
    methods: dict[str, int] = {}
    for r in rows:
        methods[r[3] or "failed"] = methods.get(r[3] or "failed", 0) + 1
    return {
        "benchmark": "pose_initial",
        "scene": "synthetic",
        "model": model.name,
        "diameter_mm": model.diameter_mm,
        "frames": frames,
        "seed": seed,
        "success_threshold_mm": limit,
        "success": float(np.mean(np.nan_to_num(e, nan=np.inf) < limit)),
        "success_symmetric": float(np.mean(np.nan_to_num(es, nan=np.inf) < limit)),
        "failed_fraction": float(np.mean(np.isnan(e))),
        "add_mm": _stats(e),
        "seconds_per_frame": _stats(t),
        "methods": methods,
        "failure_reasons": [r[4] for r in rows if r[4]],
        "samples": {"add_mm": np.round(e, 4).tolist()},
    }


def plot_pose_bench(report: dict, path: str | Path) -> Path:
    """Histogram PNG of the ADD before/after refinement (log-spaced bins, thresholds marked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    s = report["samples"]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    # matplotlib's stub types ``bins`` as int | Sequence[float] | str; it takes any 1-D array
    bins: np.ndarray | int
    if "add_before_mm" in s:
        before, after = np.asarray(s["add_before_mm"]), np.asarray(s["add_after_mm"])
        lo = max(min(before.min(), after.min()), 1e-3)
        bins = np.logspace(np.log10(lo), np.log10(max(before.max(), after.max(), 10 * lo)), 50)
        ax.hist(before, bins=bins, alpha=0.6, label="before ICP (perturbed)", color="tab:red")  # type: ignore[arg-type]
        ax.hist(after, bins=bins, alpha=0.7, label="after ICP", color="tab:green")  # type: ignore[arg-type]
        for th in report["thresholds_mm"]:
            ax.axvline(th, color="grey", lw=0.6, ls="--")
        ax.set_title(f"pose refinement, {report['scene']}: {report['trials']} trials, "
                     f"0-{report['max_rot_deg']:g} deg / 0-{report['max_trans_mm']:g} mm")
    else:
        e = np.asarray(s["add_mm"], np.float64)
        e = e[np.isfinite(e)]
        bins = np.logspace(np.log10(max(e.min(), 1e-3)), np.log10(max(e.max(), 1.0)), 30) if len(e) else 10
        ax.hist(e, bins=bins, color="tab:green", label="initial pose from scratch")  # type: ignore[arg-type]
        ax.axvline(report["success_threshold_mm"], color="grey", ls="--", label="10 % of diameter")
        ax.set_title(f"initial pose, {report['frames']} synthetic frames")
    ax.set_xscale("log")
    ax.set_xlabel("ADD (mm)")
    ax.set_ylabel("count")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
