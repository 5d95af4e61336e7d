"""Scene layout derived from the assembly: how it rests on the table, how far the camera stands, what is around it.

* Resting pose: the assembly's stable poses on a plane (``trimesh.poses.compute_stable_poses`` of the convex hull
  of all parts, with their common centre of mass). An assembly whose own ``-z`` is a stable support keeps its frame
  (CAD is usually drawn standing); otherwise it lies in its most probable stable pose. The resting frame has the
  lowest point on the table (z = 0) and the footprint centred on the origin.
* Scale: the table, the placement jitter, the camera's aim jitter and the distractors (size and distance) were
  made for a footprint radius of 75 mm (the motor example) and scale with the assembly's footprint radius, in
  steps of 1 % (so float noise in a CAD file never changes a scene).
* Camera distance: the sensor profile's working distance (``SensorConfig.distance_mm``) while the assembly fills
  30-75 % of the view's shorter side there; otherwise the range is scaled (same near/far ratio) to the nearest
  end of that band, within what the sensor measures (its depth range, and no nearer than half its working
  distance). An assembly that cannot be fitted raises :class:`~twinspect.core.errors.ModelError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import numpy as np

from twinspect.core.errors import ModelError
from twinspect.core.pose import Pose
from twinspect.synth.camera import Material, SceneMesh, look_at

if TYPE_CHECKING:
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.synth.parts import SynthPart
    from twinspect.synth.sensors import SensorConfig

__all__ = ["Layout", "derive_layout", "resting_pose", "environment", "waypoints", "REFERENCE_RADIUS_MM",
           "FILL_BAND", "MIN_SPAN_PX"]

REFERENCE_RADIUS_MM = 75.0
FILL_BAND = (0.30, 0.75)  # share of the view's shorter side the assembly's diameter covers
MIN_SPAN_PX = 48  # an assembly must span at least this many pixels at the nearest camera distance


@dataclass(frozen=True)
class Layout:
    """Where things are in a scene (mm). ``model_to_table`` puts the assembly at rest on the table origin."""

    model_to_table: Pose = field(default_factory=Pose.identity)
    scale: float = 1.0
    distance_mm: tuple[float, float] = (420.0, 480.0)
    target_z_mm: float = 8.0
    footprint_radius_mm: float = 75.0
    diameter_mm: float = 150.0
    height_mm: float = 20.0
    stable_pose: str = "as drawn"

    @property
    def table_mm(self) -> float:
        return 900.0 * max(self.scale, 1.0)

    @property
    def placement_mm(self) -> float:
        return 25.0 * self.scale

    @property
    def target_jitter_mm(self) -> float:
        return 8.0 * self.scale

    def to_json(self) -> dict:
        return {"model_to_table": {"R": self.model_to_table.R.reshape(-1).tolist(),
                                   "t_mm": self.model_to_table.t_mm.tolist()},
                "resting": self.stable_pose, "scale": self.scale, "camera_distance_mm": list(self.distance_mm),
                "target_z_mm": self.target_z_mm, "footprint_radius_mm": round(self.footprint_radius_mm, 3),
                "diameter_mm": round(self.diameter_mm, 3), "height_mm": round(self.height_mm, 3),
                "table_mm": self.table_mm}


def _all_points(parts: list[SynthPart]) -> np.ndarray:
    pts = [np.asarray(p.vertices) for p in parts if p.present]
    if not pts:
        raise ModelError("the assembly has no part with triangles; expected at least one part with faces")
    return np.concatenate(pts)


def _centre_of_mass(parts: list[SynthPart], pts: np.ndarray) -> np.ndarray:
    import trimesh

    masses, centres = [], []
    for p in parts:
        if p.present and p.watertight:
            m = trimesh.Trimesh(p.vertices, p.faces, process=False)
            vol = abs(float(m.volume))
            if vol > 0:
                masses.append(vol)
                centres.append(m.center_mass)
    if not masses:
        return cast(np.ndarray, pts.mean(axis=0))
    return cast(np.ndarray, np.average(np.asarray(centres), axis=0, weights=np.asarray(masses)))


def resting_pose(parts: list[SynthPart]) -> tuple[np.ndarray, str]:
    """(3, 3) rotation that lays the assembly on a stable face, and how it was chosen
    (:func:`~twinspect.cad.resting.resting_rotation`)."""
    from twinspect.cad.resting import resting_rotation

    pts = _all_points(parts)
    return resting_rotation(pts, _centre_of_mass(parts, pts))


def _fit_distance(diameter: float, sensor: SensorConfig, intr: CameraIntrinsics) -> tuple[float, float]:
    near, far = (float(x) for x in sensor.distance_mm)
    view = min(intr.width / intr.fx, intr.height / intr.fy)  # shorter view side per mm of distance
    lo_band, hi_band = FILL_BAND
    if diameter / (near * view) <= hi_band and diameter / (far * view) >= lo_band:
        return near, far  # the sensor's own working distance suits the assembly
    if diameter / (near * view) > hi_band:  # too large: back off until it fills hi_band at the near end
        d0 = diameter / (hi_band * view)
        d1 = d0 * far / near
    else:  # too small: come closer until it fills lo_band at the far end
        d1 = diameter / (lo_band * view)
        d0 = d1 * near / far
    lo_lim = max(sensor.min_depth_mm + diameter / 2, 0.5 * near)
    hi_lim = sensor.max_depth_mm - diameter / 2
    if d1 > hi_lim:
        d0, d1 = hi_lim * near / far, hi_lim
    if d0 < lo_lim:
        d0, d1 = lo_lim, lo_lim * far / near
    short_px = min(intr.width, intr.height)
    if diameter / (d0 * view) > 0.95 or d1 > hi_lim + 1e-6:
        largest = 0.95 * view * sensor.max_depth_mm / (1 + 0.475 * view)
        raise ModelError(f"the assembly is {diameter:.0f} mm across; the {sensor.name} sensor (depth up to "
                         f"{sensor.max_depth_mm:.0f} mm) cannot see all of it from within its range: expected at "
                         f"most about {largest:.0f} mm (check 'mesh_unit' in the assembly file)")
    span_px = diameter / (d0 * view) * short_px
    if span_px < MIN_SPAN_PX:
        smallest = MIN_SPAN_PX / short_px * lo_lim * view
        raise ModelError(f"the assembly is {diameter:.1f} mm across and would span {span_px:.0f} px at the "
                         f"{sensor.name} sensor's nearest distance ({lo_lim:.0f} mm, {intr.width}x{intr.height}); "
                         f"expected at least about {smallest:.0f} mm (check 'mesh_unit' in the assembly file)")
    return round(d0, 1), round(d1, 1)


def derive_layout(parts: list[SynthPart], sensor: SensorConfig, intr: CameraIntrinsics,
                  distance_mm: tuple[float, float] | None = None) -> Layout:
    """The scene layout of an assembly for a sensor and resolution (see the module docstring)."""
    R, how = resting_pose(parts)
    pts = _all_points(parts) @ R.T
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    shift = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    radius = float(np.max(np.hypot(pts[:, 0] + shift[0], pts[:, 1] + shift[1])))
    if np.allclose(R, np.eye(3), atol=1e-9) and float(np.abs(shift).max()) <= 1e-3 * max(radius, 1.0):
        model_to_table = Pose.identity()  # already at rest about the origin: keep the frame exactly
    else:
        model_to_table = Pose(R, shift)
    rest = pts + shift
    centre = (rest.min(axis=0) + rest.max(axis=0)) / 2
    diameter = 2.0 * float(np.max(np.linalg.norm(rest - centre, axis=1)))
    height = float(rest[:, 2].max() - rest[:, 2].min())
    if distance_mm is None:
        distance_mm = _fit_distance(diameter, sensor, intr)
    scale = max(round(radius / REFERENCE_RADIUS_MM, 2), 0.01)
    return Layout(model_to_table, scale, distance_mm, round(0.4 * height, 3), radius, diameter, height, how)


def environment(rng: np.random.Generator, layout: Layout, n_distractors: tuple[int, int], centre_xy: np.ndarray
                ) -> tuple[list[SceneMesh], list]:
    """The table (textured box, top at z = 0) and ``n_distractors`` boxes / cylinders around the assembly."""
    import trimesh

    s = layout.scale
    table = trimesh.creation.box(extents=(layout.table_mm, layout.table_mm, 20))
    tv = np.asarray(table.vertices) - [0, 0, 10]
    tcol = cast("tuple[int, int, int]", tuple(int(c) for c in rng.integers([120, 105, 80], [175, 155, 130])))
    meshes = [SceneMesh(tv, np.asarray(table.faces), Material(tcol, 0.05, 10.0, texture=True))]
    info = []
    n = int(rng.integers(n_distractors[0], n_distractors[1] + 1))
    for _ in range(n):
        r = rng.uniform(125 * s, 210 * s)
        a = rng.uniform(0, 2 * np.pi)
        c = centre_xy + r * np.array([np.cos(a), np.sin(a)])
        if rng.random() < 0.5:
            ext = rng.uniform(20 * s, 55 * s, 3)
            m = trimesh.creation.box(extents=ext)
            height = ext[2]
            kind = "box"
        else:
            height = rng.uniform(20 * s, 70 * s)
            m = trimesh.creation.cylinder(radius=rng.uniform(10 * s, 25 * s), height=height, sections=32)
            kind = "cylinder"
        yaw = rng.uniform(0, 2 * np.pi)
        Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        v = np.asarray(m.vertices) @ Rz.T + [c[0], c[1], height / 2]
        col = cast("tuple[int, int, int]", tuple(int(x) for x in rng.integers(30, 230, 3)))
        meshes.append(SceneMesh(v, np.asarray(m.faces), Material(col, 0.2, 25.0)))
        info.append({"kind": kind, "center_mm": [float(c[0]), float(c[1])], "height_mm": float(height)})
    return meshes, info


def waypoints(rng: np.random.Generator, layout: Layout, elevation_deg: tuple[float, float], n: int) -> list[Pose]:
    """``n`` world-to-camera poses on a hemisphere around the table origin, evenly spread in azimuth."""
    poses = []
    az0 = rng.uniform(0, 2 * np.pi)
    j = layout.target_jitter_mm
    for k in range(n):
        az = az0 + 2 * np.pi * k / n + rng.uniform(-0.2, 0.2)
        el = np.deg2rad(rng.uniform(*elevation_deg))
        d = rng.uniform(*layout.distance_mm)
        eye = d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        target = np.array([rng.uniform(-j, j), rng.uniform(-j, j), layout.target_z_mm])
        poses.append(look_at(eye, target))
    return poses
