"""Pose benchmark: ICP refinement from perturbed poses (the paper's Fig. 5) and initial pose from scratch.

The scenes come from :mod:`twinspect.synth.scenes` (the motor imaged by the camera simulator) and
:mod:`twinspect.synth.real` (the real LM-O frame).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from twinspect.bench.pose_plot import plot_pose_bench
from twinspect.core.errors import ConfigError
from twinspect.core.pose import Pose
from twinspect.synth.real import lmo_scene
from twinspect.synth.scenes import MotorSceneSimulator

__all__ = ["perturb_pose", "bench_refine", "bench_initial", "plot_pose_bench", "ADD_THRESHOLDS_MM", "REFINE_PEERS",
           "INITIAL_PEERS"]

log = logging.getLogger(__name__)

ADD_THRESHOLDS_MM = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0)

REFINE_PEERS = ("open3d_icp", "open3d_icp_visible")
"""Peers of :func:`bench_refine` (:func:`~twinspect.bench.peers.open3d_icp` on every model sample / on those
Open3D's hidden point removal keeps)."""

INITIAL_PEERS = ("fpfh_ransac", "ppf")
"""Peers of :func:`bench_initial`: Open3D FPFH + RANSAC + ICP, OpenCV's point-pair features + ICP."""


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
    peers: tuple[str, ...] = REFINE_PEERS,
) -> dict:
    """Refine ``trials`` perturbed ground-truth poses by ICP; success rates at ADD thresholds (paper Fig. 5).

    Every peer in ``peers`` refines the same starts on the same frames in the same run, interleaved with ours
    (the order alternates per trial); ``peers`` and ``ratios`` of the report compare them with ours.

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
    peers : tuple of str
        Any of :data:`REFINE_PEERS`: ``open3d_icp`` (Open3D multi-scale point-to-plane ICP of every model sample
        onto the observed cloud, our scales), ``open3d_icp_visible`` (the same on the samples Open3D's hidden point
        removal keeps at the start pose).

    Returns
    -------
    dict
        JSON-ready report; ``samples`` holds the per-trial ADD before/after (mm) for the histogram.
    """
    from dataclasses import replace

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
    run_peers = _refine_peers(peers, model, config)
    rows = []
    peer_rows: dict[str, list[tuple[float, float, float]]] = {name: [] for name in run_peers}
    with create_renderer(model) as renderer:
        for i in range(trials):
            frame, gt, box = items[i % len(items)]
            init = perturb_pose(gt, max_rot_deg, max_trans_mm, rng)
            if i % 2:  # peers first on odd trials: drift and caches hit both alike
                _run_refine_peers(run_peers, peer_rows, frame, init, gt, box, points, twins)
            rows.append(_refine_row(refine_pose(frame, model, renderer, init, box=box, config=config), init, gt,
                                    points, twins))
            if not i % 2:
                _run_refine_peers(run_peers, peer_rows, frame, init, gt, box, points, twins)
            if progress is not None:
                progress("refine", i + 1, trials)
    report = _refine_report(rows, scene, model, len(items), trials, max_rot_deg, max_trans_mm, seed, n_sym, config)
    ours = {"success": report["success_after"], "ms": report["refine_ms"]["median"]}
    report["peers"] = {name: _peer_summary(peer_rows[name], p.describe, p.setup_ms, "refine_ms")
                       for name, p in run_peers.items()}
    report["ratios"] = {name: _ratios(ours, report["peers"][name], "refine_ms") for name in run_peers}
    report["samples"]["peer_add_after_mm"] = {name: np.round([r[0] for r in peer_rows[name]], 5).tolist()
                                              for name in run_peers}
    return report


def _refine_row(res: Any, init: Pose, gt: Pose, points: np.ndarray, twins: list[np.ndarray]) -> tuple:
    """One trial of our refinement: ADD, rotation (deg, Frobenius) and translation errors before / after, ms,
    the ADD to the nearest symmetric twin, failed and the reason's code."""
    from twinspect.evaluate.pose_metrics import add, rotation_error_deg, rotation_error_frobenius, translation_error_mm

    est = res.estimate
    return (add(init, gt, points), add(est, gt, points),
            rotation_error_deg(init.R, gt.R), rotation_error_deg(est.R, gt.R),
            rotation_error_frobenius(init.R, gt.R), rotation_error_frobenius(est.R, gt.R),
            translation_error_mm(init.t_mm, gt.t_mm), translation_error_mm(est.t_mm, gt.t_mm),
            res.time_ms, min(add(est, Pose(gt.R @ T, gt.t_mm), points) for T in twins),
            res.failed, _reason_code(res.reason))


@dataclass
class _Peer:
    """A peer of a benchmark: ``run(frame, start_or_None, box) -> PeerResult`` and its one-time set-up."""

    run: Callable[..., Any]
    describe: str
    setup_ms: float


def _refine_peers(names: tuple[str, ...], model, config) -> dict[str, _Peer]:
    """The refinement peers named in ``names`` (model samples made once, timed as set-up)."""
    from twinspect.bench.peers import PeerICPConfig, model_cloud, open3d_icp

    unknown = [n for n in names if n not in REFINE_PEERS]
    if unknown:
        raise ConfigError(f"unknown refinement peers {unknown}; expected some of {list(REFINE_PEERS)}")
    t0 = time.perf_counter()
    cloud = model_cloud(model, PeerICPConfig().model_points)
    setup_ms = (time.perf_counter() - t0) * 1e3
    out = {}
    for name in names:
        cfg = PeerICPConfig.like(config, visible_only=name == "open3d_icp_visible")
        what = "hidden-point-removed" if cfg.visible_only else "all"
        out[name] = _Peer(partial(_peer_icp, open3d_icp, cloud, cfg),
                          f"Open3D registration_icp, point-to-plane, scales (voxel/max corr. mm) "
                          f"{', '.join(f'{s.voxel_mm:g}/{s.max_corr_mm:g}' for s in cfg.scales)}, "
                          f"{what} model samples onto the observed cloud (normals estimated)", setup_ms)
    return out


def _peer_icp(icp: Callable[..., Any], cloud, cfg, frame, init, box):
    return icp(frame, cloud, init, box, cfg)


def _run_refine_peers(run_peers: dict[str, _Peer], peer_rows: dict, frame, init: Pose, gt: Pose, box, points,
                      twins) -> None:
    """Every peer refines ``init``; appends (ADD, ms, symmetric ADD) per peer (NaN ADD when it gave no pose)."""
    from twinspect.core.errors import TwinspectError
    from twinspect.evaluate.pose_metrics import add

    for name, peer in run_peers.items():
        t0 = time.perf_counter()
        try:
            r = peer.run(frame, init, box)
            est, ms = r.pose, r.time_ms
        except TwinspectError as exc:
            log.debug("peer %s gave no pose: %s", name, exc)
            est, ms = None, (time.perf_counter() - t0) * 1e3
        if est is None:
            peer_rows[name].append((np.nan, ms, np.nan))
        else:
            peer_rows[name].append((add(est, gt, points), ms,
                                    min(add(est, Pose(gt.R @ T, gt.t_mm), points) for T in twins)))


def _peer_summary(rows: list, describe: str, setup_ms: float, time_key: str, scale: float = 1.0,
                  thresholds: tuple[float, ...] = ADD_THRESHOLDS_MM) -> dict:
    """A peer's success rates (ADD, and ADD up to the model's symmetry), ADD and time statistics."""
    from twinspect.evaluate.pose_metrics import success_rates

    a = np.array(rows, np.float64).reshape(-1, 3)
    return {
        "method": describe,
        "success": success_rates(a[:, 0], thresholds),
        "success_symmetric": success_rates(a[:, 2], thresholds),
        "no_pose_fraction": float(np.mean(np.isnan(a[:, 0]))) if len(a) else 0.0,
        "add_mm": _stats(a[:, 0]),
        time_key: _stats(a[:, 1] * scale),
        "setup_ms": round(setup_ms, 1),
    }


def _ratios(ours: dict, peer: dict, time_key: str) -> dict:
    """Ours against a peer: success ours / peer (None where the peer's is 0) and ours - peer per threshold, and
    the peer's median time over ours (> 1: the peer is slower)."""
    def div(a: float, b: float) -> float | None:
        return round(a / b, 4) if b > 0 and np.isfinite(a) and np.isfinite(b) else None

    return {
        "success_ours_over_peer": {th: div(v, peer["success"][th]) for th, v in ours["success"].items()},
        "success_ours_minus_peer": {th: round(v - peer["success"][th], 4) for th, v in ours["success"].items()},
        f"{time_key}_peer_over_ours": div(peer[time_key]["median"], ours["ms"]),
    }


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
                  progress=None, peers: tuple[str, ...] = INITIAL_PEERS, fpfh=None, ppf=None) -> dict:
    """Initial pose from scratch (plane detector + :func:`estimate_initial_pose`) on ``frames`` synthetic scenes.

    Success = not failed and ADD < 10 % of the diameter; ``success_symmetric`` also accepts a pose off by a
    multiple of 360 / symmetry_order about the model z axis (geometry right, coil wrong). Every peer in ``peers``
    (:data:`INITIAL_PEERS`: ``fpfh_ransac``, Open3D FPFH + RANSAC + ICP; ``ppf``, OpenCV's ``ppf_match_3d`` + its
    ICP) runs on the same frames and the same detection in the same run, the order rotating per frame; every
    method's seconds per frame include the detection (timed once per frame), not the peers' one-time model
    set-up (``setup_ms``: sampling, model features, PPF training). ``fpfh`` / ``ppf``: their
    :class:`~twinspect.bench.peers.FPFHConfig` / :class:`~twinspect.bench.peers.PPFConfig`.
    """
    from twinspect.detect.plane import PlaneDetector
    from twinspect.pose.initial import InitialPoseConfig, estimate_initial_pose
    from twinspect.pose.scores import rot_z as _rot_z
    from twinspect.render import create_renderer

    config = config or InitialPoseConfig()
    sim = MotorSceneSimulator()
    model = sim.model
    points = model.sample_points(4000, seed=0)
    limit = 0.1 * model.diameter_mm
    n = max(int(model.symmetry_order), 1)
    twins = [_rot_z(k * 360.0 / n) for k in range(n)]
    rows = []
    run_peers = _initial_peers(peers, model, config, fpfh, ppf)
    peer_rows: dict[str, list[tuple[float, float, float]]] = {name: [] for name in run_peers}
    with sim, create_renderer(model) as renderer:
        detector = PlaneDetector(model)
        for i in range(frames):
            sc = sim.scene(seed + 1000 + i, depth_noise_mm=depth_noise_mm, distractors=distractors)
            t0 = time.perf_counter()
            dets = detector.detect(sc.frame)
            detect_s = time.perf_counter() - t0
            order = ["ours", *run_peers]
            order = order[i % len(order):] + order[: i % len(order)]
            for name in order:
                if name != "ours":
                    box = dets[0].bbox_xyxy if dets else None
                    _run_initial_peer(name, run_peers[name], peer_rows[name], sc, box, detect_s, points, twins)
                    continue
                t0 = time.perf_counter()
                res = estimate_initial_pose(sc.frame, model, renderer, dets[0] if dets else None, config)
                rows.append(_initial_row(res, sc.pose_gt, points, twins, detect_s + time.perf_counter() - t0))
            if progress is not None:
                progress("initial pose", i + 1, frames)
    report = _initial_report(rows, model, frames, seed, limit)
    ours = {"success": {"adds_10pct": report["success"]}, "ms": report["seconds_per_frame"]["median"]}
    report["peers"] = {}
    report["ratios"] = {}
    for name, peer in run_peers.items():
        summ = _peer_summary(peer_rows[name], peer.describe, peer.setup_ms, "seconds_per_frame",
                             thresholds=(limit,))
        summ["success"], summ["success_symmetric"] = summ["success"][limit], summ["success_symmetric"][limit]
        report["peers"][name] = summ
        rat = _ratios(ours, {**summ, "success": {"adds_10pct": summ["success"]}}, "seconds_per_frame")
        report["ratios"][name] = {k: (v["adds_10pct"] if isinstance(v, dict) else v) for k, v in rat.items()}
    report["samples"]["peer_add_mm"] = {name: np.round([r[0] for r in peer_rows[name]], 4).tolist()
                                        for name in run_peers}
    return report


def _initial_row(res, gt: Pose | None, points: np.ndarray, twins: list[np.ndarray], seconds: float) -> tuple:
    """(ADD, symmetric ADD, s, method, failure reason) of one of our initial poses."""
    from twinspect.evaluate.pose_metrics import add

    if res.failed or res.pose is None or gt is None:
        return (np.nan, np.nan, seconds, res.method, res.reason or "no ground truth")
    est = res.pose
    esym = min(add(Pose(gt.R @ T, gt.t_mm), est, points) for T in twins)
    return (add(est, gt, points), esym, seconds, res.method, "")


def _initial_peers(names: tuple[str, ...], model, config, fpfh, ppf) -> dict[str, _Peer]:
    """The initial-pose peers named in ``names``, their models prepared (timed as ``setup_ms``)."""
    from twinspect.bench.peers import FPFHConfig, PPFConfig, PPFMatcher, fpfh_model, fpfh_ransac_pose, model_cloud

    unknown = [n for n in names if n not in INITIAL_PEERS]
    if unknown:
        raise ConfigError(f"unknown initial-pose peers {unknown}; expected some of {list(INITIAL_PEERS)}")
    out = {}
    if "fpfh_ransac" in names:
        fcfg = fpfh or FPFHConfig(config.fpfh_voxel_mm, config.fpfh_radius_mm, config.ransac_iterations,
                                  config.ransac_confidence, above_mm=config.above_mm, seed=config.seed)
        t0 = time.perf_counter()
        fm = fpfh_model(model_cloud(model, 30000, config.seed), fcfg)
        out["fpfh_ransac"] = _Peer(partial(fpfh_ransac_pose, model=fm, config=fcfg),
                                   f"Open3D FPFH ({fcfg.voxel_mm:g} mm voxel, {fcfg.feature_radius_mm:g} mm radius) + "
                                   f"RANSAC ({fcfg.ransac_iterations} iterations) + Open3D multi-scale ICP",
                                   (time.perf_counter() - t0) * 1e3)
    if "ppf" in names:
        pcfg = ppf or PPFConfig()
        matcher = PPFMatcher(model, pcfg)
        out["ppf"] = _Peer(matcher.estimate, f"OpenCV ppf_match_3d.PPF3DDetector({pcfg.relative_sampling_step:g}, "
                                             f"{pcfg.relative_distance_step:g}), top {pcfg.top_k} + "
                                             f"ppf_match_3d_ICP", matcher.setup_ms)
    return out


def _run_initial_peer(name: str, peer: _Peer, rows: list, sc, box, detect_s: float, points: np.ndarray,
                      twins: list[np.ndarray]) -> None:
    """One peer on one frame: appends (ADD, s incl. detection, symmetric ADD); NaN ADD when it gave no pose."""
    from twinspect.core.errors import TwinspectError
    from twinspect.evaluate.pose_metrics import add

    t0 = time.perf_counter()
    est = None
    if box is not None:
        try:
            est = peer.run(sc.frame, box=box).pose
        except TwinspectError as exc:
            log.debug("peer %s gave no pose: %s", name, exc)
    seconds = detect_s + time.perf_counter() - t0
    gt = sc.pose_gt
    if est is None or gt is None:
        rows.append((np.nan, seconds, np.nan))
    else:
        rows.append((add(est, gt, points), seconds, min(add(Pose(gt.R @ T, gt.t_mm), est, points) for T in twins)))


def _initial_report(rows: list, model, frames: int, seed: int, limit: float) -> dict:
    """The JSON report of our initial poses (:func:`bench_initial`) from their rows."""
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
