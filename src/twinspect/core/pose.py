"""Rigid model-to-camera poses (BOP convention: ``x_cam = R @ x_model + t``, t in mm)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from twinspect.core.errors import PoseError

__all__ = ["Pose", "check_rotation"]

_ROT_TOL = 1e-3  # BOP files round rotations to ~8 digits; a few 1e-4 of drift is common


def check_rotation(R: ArrayLike, name: str = "R", tol: float = _ROT_TOL) -> np.ndarray:
    """Return ``R`` as a (3, 3) float64 rotation or raise :class:`PoseError`.

    A matrix passes when ``R^T R = I`` within ``tol`` (max abs) and ``det R = +1``; it is then
    snapped to the nearest rotation (SVD), so rounding in files does not accumulate downstream.
    """
    arr = np.asarray(R, dtype=np.float64)
    if arr.size != 9:
        raise PoseError(f"{name} must be a 3x3 rotation matrix (9 values), got shape {arr.shape}")
    arr = arr.reshape(3, 3)
    if not np.all(np.isfinite(arr)):
        raise PoseError(f"{name} contains NaN or inf: {arr.tolist()}")
    err = np.abs(arr.T @ arr - np.eye(3)).max()
    det = np.linalg.det(arr)
    if err > tol or det <= 0:
        raise PoseError(
            f"{name} is not a rotation matrix: max |R^T R - I| = {err:.2e} (expected < {tol:g}), "
            f"det = {det:.4f} (expected +1)"
        )
    if err > 1e-12:
        u, _, vt = np.linalg.svd(arr)
        arr = u @ vt
    return arr


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform, by default model-to-camera.

    Parameters
    ----------
    R : (3, 3) float
        Rotation matrix.
    t_mm : (3,) float
        Translation in mm.
    """

    R: np.ndarray
    t_mm: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        R = check_rotation(self.R)
        t = np.asarray(self.t_mm, dtype=np.float64).reshape(-1)
        if t.shape != (3,):
            raise PoseError(f"t_mm must have 3 values, got shape {np.shape(self.t_mm)}")
        if not np.all(np.isfinite(t)):
            raise PoseError(f"t_mm contains NaN or inf: {t.tolist()}")
        R = R.copy()
        R.setflags(write=False)
        t = t.copy()
        t.setflags(write=False)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t_mm", t)

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_matrix(cls, T: ArrayLike) -> Pose:
        """Build from a 4x4 homogeneous matrix (translation in mm)."""
        arr = np.asarray(T, dtype=np.float64)
        if arr.shape != (4, 4):
            raise PoseError(f"pose matrix must be 4x4, got shape {arr.shape}")
        if np.any(np.abs(arr[3] - [0, 0, 0, 1]) > 1e-9):
            raise PoseError(f"last row of a pose matrix must be [0, 0, 0, 1], got {arr[3].tolist()}")
        return cls(arr[:3, :3], arr[:3, 3])

    @classmethod
    def from_rotvec(cls, rotvec_rad: ArrayLike, t_mm: ArrayLike) -> Pose:
        """Build from an axis-angle vector (radians) and a translation in mm."""
        import cv2

        R, _ = cv2.Rodrigues(np.asarray(rotvec_rad, dtype=np.float64).reshape(3, 1))
        return cls(R, np.asarray(t_mm, dtype=np.float64))

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) float64 homogeneous matrix."""
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.t_mm
        return T

    def inverse(self) -> Pose:
        return Pose(self.R.T, -self.R.T @ self.t_mm)

    def compose(self, other: Pose) -> Pose:
        """``self @ other``: apply ``other`` first, then ``self``."""
        return Pose(self.R @ other.R, self.R @ other.t_mm + self.t_mm)

    def __matmul__(self, other: Pose) -> Pose:
        return self.compose(other)

    def apply(self, points_mm: np.ndarray) -> np.ndarray:
        """Transform (n, 3) points: ``R @ p + t``."""
        p = np.asarray(points_mm, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise PoseError(f"points must have shape (n, 3), got {p.shape}")
        out: np.ndarray = p @ self.R.T + self.t_mm
        return out

    def __repr__(self) -> str:
        return f"Pose(R={np.round(self.R, 6).tolist()}, t_mm={np.round(self.t_mm, 4).tolist()})"
