"""Pose error metrics, following the conventions of the BOP toolkit (``bop_toolkit_lib/pose_error.py``).

Poses are model-to-camera (``x_cam = R x_model + t``), translations and distances in mm.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import numpy as np

from twinspect.core.errors import PoseError
from twinspect.core.pose import Pose

__all__ = [
    "rotation_error_deg",
    "rotation_error_frobenius",
    "translation_error_mm",
    "add",
    "adds",
    "success_rates",
    "summarize",
]


def _rot(R, name: str) -> np.ndarray:
    arr = np.asarray(R, dtype=np.float64)
    if arr.shape != (3, 3):
        raise PoseError(f"{name} must be a (3, 3) rotation matrix, got shape {arr.shape}")
    return arr


def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise PoseError(f"points must have shape (n, 3) with n > 0, got {p.shape}")
    return p


def rotation_error_deg(R_est, R_gt) -> float:
    """Geodesic rotation error in degrees: ``arccos((tr(R_est R_gt^T) - 1) / 2)`` (BOP ``re``), in [0, 180]."""
    Re, Rg = _rot(R_est, "R_est"), _rot(R_gt, "R_gt")
    cos = np.clip((np.trace(Re @ Rg.T) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.rad2deg(np.arccos(cos)))


def rotation_error_frobenius(R_est, R_gt) -> float:
    """``||R_est - R_gt||_F`` (the paper's rotational error, Sec. 3.3); 2 sqrt(2) sin(theta / 2) for angle theta."""
    return float(np.linalg.norm(_rot(R_est, "R_est") - _rot(R_gt, "R_gt")))


def translation_error_mm(t_est, t_gt) -> float:
    """Euclidean distance of the translations, mm (BOP ``te``)."""
    te = np.asarray(t_est, dtype=np.float64).reshape(-1)
    tg = np.asarray(t_gt, dtype=np.float64).reshape(-1)
    if te.shape != (3,) or tg.shape != (3,):
        raise PoseError(f"translations must have 3 values, got {te.shape} and {tg.shape}")
    return float(np.linalg.norm(te - tg))


def add(pose_est: Pose, pose_gt: Pose, points) -> float:
    """Average Distance of model points (ADD), mm: mean ``||T_est x - T_gt x||`` over ``points`` (n, 3) in the
    model frame (Hinterstoisser et al., ACCV 2012; BOP ``add``)."""
    p = _points(points)
    return float(np.linalg.norm(pose_est.apply(p) - pose_gt.apply(p), axis=1).mean())


def adds(pose_est: Pose, pose_gt: Pose, points) -> float:
    """Symmetric ADD (ADD-S / ADI), mm: mean distance from each ground-truth-posed point to the nearest
    estimate-posed point (Hinterstoisser et al., ACCV 2012; BOP ``adi``), via a scipy cKDTree."""
    from scipy.spatial import cKDTree

    p = _points(points)
    dist, _ = cKDTree(pose_est.apply(p)).query(pose_gt.apply(p), k=1)
    return float(np.mean(dist))


def success_rates(errors: Iterable[float], thresholds: Iterable[float]) -> dict[float, float]:
    """Fraction of ``errors`` strictly below each threshold: ``{threshold: rate}`` (rates in [0, 1]).

    NaN errors (e.g. failed estimates) count as failures at every threshold.
    """
    e = np.asarray(list(errors), dtype=np.float64)
    out = {}
    for th in thresholds:
        out[float(th)] = float(np.mean(np.nan_to_num(e, nan=np.inf) < th)) if len(e) else 0.0
    return out


def summarize(errors: Mapping[str, Iterable[float]]) -> dict[str, dict[str, float]]:
    """Mean and median of each named error list (NaN ignored)."""
    out = {}
    for k, v in errors.items():
        a = np.asarray(list(v), dtype=np.float64)
        a = a[np.isfinite(a)]
        out[k] = {"mean": float(a.mean()) if len(a) else float("nan"),
                  "median": float(np.median(a)) if len(a) else float("nan")}
    return out
