"""The ICP solver: correspondences, residuals, the Gauss-Newton step and the per-scale loops (numpy and Open3D).

Pure functions on arrays; :func:`~twinspect.pose.refine.refine_pose` orchestrates them over the scales of an
:class:`~twinspect.pose.settings.ICPConfig`. ``src`` is a pair of (n, 3) arrays (model-frame points and unit
normals of the twin's visible surface, :func:`~twinspect.pose.cloud.visible_source`); ``R, t`` the current
model-to-camera rotation (3, 3) and translation (3,) in mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from twinspect.core.pose import Pose
from twinspect.pose.cloud import ICPTarget

if TYPE_CHECKING:
    from twinspect.pose.settings import ICPConfig

__all__ = [
    "ICPScale",
    "Source",
    "correspond",
    "residuals",
    "solve_step",
    "point_to_point_system",
    "icp_numpy",
    "icp_open3d",
    "fit_stats",
    "moved_mm",
    "rodrigues",
]

Source = tuple[np.ndarray, np.ndarray]
"""Model-frame points (n, 3) and unit normals (n, 3) of the twin's visible surface, float64."""


@dataclass(frozen=True)
class ICPScale:
    """One level of the multi-scale ICP.

    Attributes
    ----------
    voxel_mm : float
        Sampling spacing of the source (rendered pixels are taken every ``voxel_mm`` on the object), mm.
    max_corr_mm : float
        Largest source-target distance of a correspondence, mm (also the Tukey kernel's width).
    iterations : int
        Most Gauss-Newton iterations at this level.
    projective : bool
        Correspondences by projecting each source point into the depth image (the full-resolution target pixel
        on its ray, KinectFusion-style: exact and O(1)) instead of the nearest neighbour in a KD-tree of the
        subsampled target. Use it at fine scales, once the pose is within a few mm.
    """

    voxel_mm: float
    max_corr_mm: float
    iterations: int
    projective: bool = False


def rodrigues(w: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of the axis-angle vector ``w`` (its direction the axis, its norm the angle in radians)."""
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * (K @ K)


def correspond(src, R, t, target: ICPTarget, scale: ICPScale, cos_normal: float):
    """Associate source points (model frame, with normals) at pose R, t; drop pairs whose normals disagree.

    Returns camera-space source points, their rotated source normals, and the target points and normals.
    """
    src_m, nrm_m = src
    p = src_m @ R.T + t
    sel, q, nt = target.associate(p, scale.max_corr_mm, scale.projective)
    ns = nrm_m[sel] @ R.T
    good = np.einsum("ij,ij->i", ns, nt) > cos_normal
    return p[sel[good]], ns[good], q[good], nt[good]


def residuals(pp, ns, q, nt, plane: str) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-plane residuals (mm) and their (n, 6) Jacobian w.r.t. a rotation about the source centroid.

    ``plane="source"``: distance of the target point to the source's tangent plane (the plane moves with the
    model; the rendered normals are exact, the depth's are noisy and mixed at creases); ``"target"``: the classic
    distance of the source point to the target's tangent plane.
    """
    c = pp.mean(0)
    if plane == "source":
        r = np.einsum("ij,ij->i", ns, pp - q)
        return r, np.hstack([np.cross(q - c, ns), ns])
    r = np.einsum("ij,ij->i", nt, pp - q)
    return r, np.hstack([np.cross(pp - c, nt), nt])


_MIN_EIGEN_RATIO = 1e-4


def solve_step(A: np.ndarray, b: np.ndarray, rho: float) -> np.ndarray | None:
    """Gauss-Newton step (rotation vector, translation mm) from the normal equations ``A x = b``, degeneracy-aware.

    The equations are solved in units where rotations are scaled by the points' RMS radius ``rho``, and directions
    whose eigenvalue is below 1e-4 of the largest (sliding along a plane, turning a cylinder) are left unchanged
    instead of being driven by noise (cf. Zhang et al., ICRA 2016, "On degeneracy of optimization-based state
    estimation problems").
    """
    s = np.array([1.0 / rho] * 3 + [1.0] * 3)
    As = A * s[:, None] * s[None, :]
    bs = b * s
    try:
        evals, evecs = np.linalg.eigh(As)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(evals)) or evals[-1] <= 0:
        return None
    keep = evals > _MIN_EIGEN_RATIO * evals[-1]
    x = evecs[:, keep] @ ((evecs[:, keep].T @ bs) / evals[keep])
    return x * s


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def point_to_point_system(o: np.ndarray, d: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal equations (6, 6), (6,) of the point-to-point residuals ``d = p - q`` (n, 3) with weights ``w`` (n,)
    for a rotation about the centroid (``o = p - c``): per point J = [-[o]x, I], summed in closed form."""
    wo = o * w[:, None]
    sw, swo = float(w.sum()), wo.sum(0)
    A = np.zeros((6, 6))
    A[:3, :3] = np.eye(3) * float(np.einsum("ij,ij->", wo, o)) - wo.T @ o
    A[:3, 3:] = _skew(swo)
    A[3:, :3] = -_skew(swo)
    A[3:, 3:] = np.eye(3) * sw
    b = -np.concatenate([np.cross(wo, d).sum(0), (d * w[:, None]).sum(0)])
    return A, b


def icp_numpy(src, R, t, target: ICPTarget, scale: ICPScale, config: ICPConfig):
    """Point-to-plane Gauss-Newton with Tukey weights; returns R, t, iterations, converged."""
    k = scale.max_corr_mm * config.kernel_scale
    cos_normal = np.cos(np.deg2rad(config.max_normal_angle_deg))
    point_term = config.point_weight > 0 and not scale.projective
    # coarse scales only bring the pose into the next one's basin: their convergence test scales with their width
    loose = max(scale.max_corr_mm / config.scales[-1].max_corr_mm, 1.0) ** config.converge_scale_power
    it = 0
    for it in range(1, scale.iterations + 1):  # noqa: B007 - the count is returned
        pp, ns, q, nt = correspond(src, R, t, target, scale, cos_normal)
        if len(pp) < 6:
            return R, t, it, False
        r, J = residuals(pp, ns, q, nt, config.plane)
        c = pp.mean(0)
        o = pp - c
        w = (1.0 - (r / k) ** 2) ** 2 * (np.abs(r) < k) if config.kernel == "tukey" else np.ones(len(r))
        Jw = J * w[:, None]
        A, b = Jw.T @ J, -Jw.T @ r
        if point_term:
            # a weak point-to-point term (nearest neighbours only) pins the directions that planes leave free
            Ap, bp = point_to_point_system(o, pp - q, config.point_weight * w)
            A, b = A + Ap, b + bp
        rho = max(float(np.sqrt(np.einsum("ij,ij->", o, o) / len(o))), 1.0)
        x = solve_step(A, b, rho)
        if x is None:
            return R, t, it, False
        # trust region: no single step beyond the correspondence distance (or ~11 deg)
        x *= min(1.0, 0.2 / max(float(np.linalg.norm(x[:3])), 1e-12),
                 scale.max_corr_mm / max(float(np.linalg.norm(x[3:])), 1e-12))
        dR = rodrigues(x[:3])
        R = dR @ R
        t = dR @ (t - c) + c + x[3:]
        if np.linalg.norm(x[:3]) < config.converge_rad * loose and np.linalg.norm(x[3:]) < config.converge_mm * loose:
            return R, t, it, True
    return R, t, it, False


def icp_open3d(src, R, t, target: ICPTarget, scale: ICPScale, config: ICPConfig):
    """One scale of Open3D's point-to-plane ``registration_icp`` (target normals); returns R, t, iterations, False."""
    import open3d as o3d

    src_m = src[0]
    reg = o3d.pipelines.registration
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    kernel = reg.TukeyLoss(scale.max_corr_mm * config.kernel_scale) if config.kernel == "tukey" else reg.L2Loss()
    res = reg.registration_icp(
        o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src_m)), target.open3d_cloud(), scale.max_corr_mm, T,
        reg.TransformationEstimationPointToPlane(kernel),
        reg.ICPConvergenceCriteria(relative_fitness=1e-7, relative_rmse=1e-7, max_iteration=scale.iterations),
    )
    Tn = np.asarray(res.transformation)
    return Tn[:3, :3].copy(), Tn[:3, 3].copy(), scale.iterations, False


def fit_stats(src, R, t, target: ICPTarget, scale: ICPScale, config: ICPConfig) -> tuple[float, float]:
    """(fitness, point-to-plane RMSE mm) of ``src`` at ``R, t`` against ``target`` at ``scale``."""
    if len(src[0]) == 0:
        return 0.0, float("inf")
    pp, ns, q, nt = correspond(src, R, t, target, scale, np.cos(np.deg2rad(config.max_normal_angle_deg)))
    if len(pp) == 0:
        return 0.0, float("inf")
    r, _ = residuals(pp, ns, q, nt, config.plane)
    return len(pp) / len(src[0]), float(np.sqrt(np.mean(r**2)))


def moved_mm(a: Pose, b: Pose, radius_mm: float) -> float:
    """How far two poses are apart: translation plus rotation angle times ``radius_mm``, mm."""
    cos = np.clip((np.trace(a.R.T @ b.R) - 1) / 2, -1.0, 1.0)
    return float(np.linalg.norm(a.t_mm - b.t_mm) + np.arccos(cos) * radius_mm)
