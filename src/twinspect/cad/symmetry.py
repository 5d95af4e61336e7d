"""A part's rotational symmetry, found in its geometry: a bolt, a bearing, a shaft or a pulley turned about its
own axis looks the same, so a local fit's turn about that axis is not a displacement.

:func:`part_spin` samples the part's surface and turns it about each of its principal axes (through its
centroid): where every test turn maps the samples onto the surface within ``rel_tol`` of the part's size, the
symmetry is continuous (order 0); else the highest order n in 2..12 whose turn by 360/n does. :func:`reduce_spin`
takes the turn about that axis out of a model-frame motion, down to the nearest symmetric one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Spin", "part_spin", "reduce_spin"]

_TEST_TURNS_DEG = (37.0, 71.0, 113.0, 199.0)  # not multiples of one another's small fractions: a continuous test
_MAX_ORDER = 12


@dataclass(frozen=True, eq=False)
class Spin:
    """A rotational symmetry: the axis (unit, model frame) through ``centre_mm``; ``order`` 0 = continuous."""

    centre_mm: np.ndarray
    axis: np.ndarray
    order: int


def _rot(axis: np.ndarray, deg: float) -> np.ndarray:
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    t = np.radians(deg)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.asarray(np.eye(3) + np.sin(t) * K + (1.0 - np.cos(t)) * (K @ K), np.float64)


def part_spin(points_mm: np.ndarray, rel_tol: float = 0.01, centre_mm: np.ndarray | None = None) -> Spin | None:
    """The rotational symmetry of a part from (n, 3) points sampled on its surface (mm), or None.

    Parameters
    ----------
    points_mm : (n, 3) float
        Surface samples (area-weighted), at least 50 (a few thousand: the spacing of the samples is the noise).
    rel_tol : float
        How far (95th percentile) turned samples may lie from the nearest other ones, beyond the samples' own
        spacing, relative to the part's diameter, for the turn to map the part onto itself (1 %: a hex bolt
        head is round at the frame's resolution; a part that is not symmetric moves by 7 % or more).
    centre_mm : (3,) float, optional
        The surface's centroid (exactly, from its triangles); the samples' mean when None.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points_mm, np.float64)
    if len(pts) < 50:
        return None
    c = pts.mean(0) if centre_mm is None else np.asarray(centre_mm, np.float64)
    q = pts - c
    size = float(np.linalg.norm(np.ptp(pts, axis=0)))
    if size <= 0:
        return None
    _, vecs = np.linalg.eigh(q.T @ q)
    # half the samples are the reference, the other half is turned: their distance to the reference, less the
    # spacing of the samples themselves (the unturned half's), is what the turn moves the surface by
    ref, probe = q[0::2], q[1::2]
    tree = cKDTree(ref)
    spacing = float(np.percentile(tree.query(probe)[0], 95))

    def maps(axis: np.ndarray, deg: float) -> bool:
        d, _ = tree.query(probe @ _rot(axis, deg).T)
        return float(np.percentile(d, 95)) - spacing <= rel_tol * size

    best: Spin | None = None
    for k in range(3):
        a = vecs[:, k]
        if all(maps(a, t) for t in _TEST_TURNS_DEG):
            return Spin(c, a, 0)
        for n in range(_MAX_ORDER, 1, -1):
            if maps(a, 360.0 / n):
                if best is None or n > best.order:
                    best = Spin(c, a, n)
                break
    return best


def reduce_spin(delta: np.ndarray, spin: Spin | None) -> np.ndarray:
    """(4, 4): the model-frame motion ``delta`` of a part with ``spin`` after first turning the part about its
    axis by the symmetric turn (a multiple of 360/order, any for a continuous one) that leaves the least turn;
    ``delta`` itself without a symmetry. Both put the part's surface at the same place."""
    if spin is None:
        return np.asarray(delta, np.float64)
    R = np.asarray(delta, np.float64)[:3, :3]
    a = spin.axis / np.linalg.norm(spin.axis)
    # the twist of R about a (swing-twist): from the quaternion's part along a
    w = np.sqrt(max(0.0, 1.0 + np.trace(R))) / 2.0
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (4.0 * w) if w > 1e-6 else \
        _axis_of_half_turn(R)
    twist = np.degrees(2.0 * np.arctan2(float(v @ a), w if w > 1e-6 else 0.0))
    # R = swing @ twist: a turn by ``undo`` about the axis first leaves the twist ``twist + undo``
    step = 360.0 / spin.order if spin.order else 0.0
    undo = -twist if spin.order == 0 else -step * float(np.round(twist / step))
    T = np.eye(4)
    T[:3, :3] = _rot(a, undo)
    T[:3, 3] = spin.centre_mm - T[:3, :3] @ spin.centre_mm
    return np.asarray(delta, np.float64) @ T


def _axis_of_half_turn(R: np.ndarray) -> np.ndarray:
    """The unit axis of a half turn ``R`` (the quaternion's vector part: sin 90 deg = 1)."""
    M = (R + np.eye(3)) / 2.0
    k = int(np.argmax(np.diag(M)))
    return np.asarray(M[:, k] / np.sqrt(max(float(M[k, k]), 1e-12)), np.float64)
