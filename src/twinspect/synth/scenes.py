"""Synthetic scenes for tests and benchmarks: the motor imaged by the camera simulator, and any model on a table.

:class:`MotorSceneSimulator` gives views of the axial-flux motor from :mod:`twinspect.synth`'s camera simulator
(ray cast, lit, structured-light depth noise, dropouts, distractors); :class:`SceneSimulator` renders arbitrary
models with the twin renderer and Lambertian shading from depth normals (tiny scenes for unit tests).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np

from twinspect.cad.model import Part, TwinModel
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.frame import RGBDFrame
from twinspect.core.geometry import depth_normals
from twinspect.core.pose import Pose
from twinspect.synth.camera import look_at
from twinspect.synth.motor import COIL_COLORS

__all__ = [
    "SyntheticScene",
    "SceneSimulator",
    "MotorSceneSimulator",
    "motor_like_model",
    "table_model",
    "box_part",
    "synthetic_scene",
    "KINECT_VGA",
]

KINECT_VGA = CameraIntrinsics(fx=572.4114, fy=573.57043, cx=325.2611, cy=242.04899, width=640, height=480)
"""The LINEMOD / LM-O Kinect v1 intrinsics (640x480)."""


def box_part(size, centre, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (mm) and faces of a box of ``size`` centred at ``centre``, turned by ``yaw`` rad about z."""
    import trimesh

    m = trimesh.creation.box(extents=size)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(m.vertices) @ R.T + np.asarray(centre, float), np.asarray(m.faces)


def motor_like_model(
    n_coils: int = 12,
    plate_radius_mm: float = 75.0,
    plate_height_mm: float = 8.0,
    coil_size_mm: tuple[float, float, float] = (24.0, 16.0, 14.0),
    coil_radius_mm: float = 55.0,
) -> TwinModel:
    """A motor-like assembly: a plate (z in [0, height], axis on z) and ``n_coils`` boxes of distinct colours.

    Coil ``i`` (radial x tangential x height ``coil_size_mm``) sits on the plate at azimuth ``i * 360 / n_coils``
    deg; the geometry is ``n_coils``-fold symmetric about the model z axis, the colours are not.
    """
    import trimesh

    plate = trimesh.creation.cylinder(radius=plate_radius_mm, height=plate_height_mm, sections=96)
    pv = np.asarray(plate.vertices) + [0.0, 0.0, plate_height_mm / 2]
    grey = (105, 110, 118)
    items = [(Part(0, "base_plate", "plate", grey), pv, np.asarray(plate.faces), np.tile(grey, (len(pv), 1)))]
    for i in range(n_coils):
        a = 2 * np.pi * i / n_coils
        centre = (coil_radius_mm * np.cos(a), coil_radius_mm * np.sin(a), plate_height_mm + coil_size_mm[2] / 2)
        v, f = box_part(coil_size_mm, centre, a)
        col = COIL_COLORS[i % len(COIL_COLORS)]
        items.append((Part(i + 1, f"coil_{i:02d}", f"coil_{i:02d}", col), v, f, np.tile(col, (len(v), 1))))
    return TwinModel.merge(items, name="motor_like", symmetry_order=n_coils)


def _flat_model(vertices, faces, color, name: str) -> TwinModel:
    v = np.asarray(vertices, np.float32)
    return TwinModel(v, faces, np.tile(np.asarray(color, np.uint8), (len(v), 1)), np.zeros(len(faces), np.int16),
                     (Part(0, name, name, cast("tuple[int, int, int]", tuple(int(c) for c in color))),), name=name)


def table_model(half_mm: float = 1500.0, color=(150, 142, 128)) -> TwinModel:
    """A square table top at z = 0 (normal +z), ``2 * half_mm`` wide."""
    v = [[-half_mm, -half_mm, 0], [half_mm, -half_mm, 0], [half_mm, half_mm, 0], [-half_mm, half_mm, 0]]
    return _flat_model(v, np.array([[0, 1, 2], [0, 2, 3]]), color, "table")


def _distractor_model() -> TwinModel:
    v, f = box_part((40.0, 30.0, 25.0), (0.0, 0.0, 12.5))
    return _flat_model(v, f, (70, 90, 160), "distractor")


@dataclass(frozen=True, eq=False)
class SyntheticScene:
    """A simulated RGB-D view of the model on a table.

    Attributes
    ----------
    frame : RGBDFrame
        Shaded colour, noisy depth (mm).
    model : TwinModel
        The object.
    pose_gt : Pose or None
        Model-to-camera ground truth; None for a scene without the object.
    box : tuple of 4 int or None
        Box ``(x0, y0, x1, y1)`` (end exclusive) of the object's visible pixels; None without the object.
    visible_mask : (H, W) bool
        Pixels where the object is seen.
    table_to_camera : Pose
        The table frame (z up, top at z = 0) in the camera.
    """

    frame: RGBDFrame
    model: TwinModel
    pose_gt: Pose | None
    box: tuple[int, int, int, int] | None
    visible_mask: np.ndarray
    table_to_camera: Pose


class SceneSimulator:
    """Renders synthetic scenes of one model; holds the renderers (reuse one simulator for many scenes)."""

    def __init__(self, model: TwinModel | None = None, intrinsics: CameraIntrinsics = KINECT_VGA,
                 backend: str = "moderngl") -> None:
        from twinspect.render import create_renderer

        self.model = model if model is not None else motor_like_model()
        self.intrinsics = intrinsics
        self._object = create_renderer(self.model, backend)
        self._table = create_renderer(table_model(), backend)
        self._distractor = create_renderer(_distractor_model(), backend)

    def close(self) -> None:
        for r in (self._object, self._table, self._distractor):
            r.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def scene(
        self,
        seed: int,
        with_object: bool = True,
        depth_noise_mm: float = 0.2,
        distractors: int = 0,
        tilt_deg: tuple[float, float] = (20.0, 35.0),
        height_mm: float = 450.0,
    ) -> SyntheticScene:
        """One scene: random placement and yaw of the object, random camera tilt/azimuth, seeded."""
        import cv2

        rng = np.random.default_rng(seed)
        intr = self.intrinsics
        yaw = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        obj_to_table = Pose(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), np.array([*rng.uniform(-40, 40, 2), 0.0]))
        centre = obj_to_table.apply(self.model.bounds_mm.mean(0)[None])[0]
        tilt, azim = np.deg2rad(rng.uniform(*tilt_deg)), rng.uniform(0, 2 * np.pi)
        target = centre + np.array([*rng.uniform(-15, 15, 2), 0.0])
        direction = np.array([np.sin(tilt) * np.cos(azim), np.sin(tilt) * np.sin(azim), np.cos(tilt)])
        eye = target + direction * height_mm / np.cos(tilt)
        table_to_cam = look_at(eye, target, roll_rad=rng.uniform(-0.25, 0.25))

        layers = [(self._table.render(table_to_cam, intr), -1)]
        for k in range(distractors):
            ang = rng.uniform(0, 2 * np.pi)
            rad = rng.uniform(130, 170)
            dpose = Pose.from_rotvec([0, 0, rng.uniform(0, np.pi)], [centre[0] + rad * np.cos(ang),
                                                                      centre[1] + rad * np.sin(ang), 0.0])
            layers.append((self._distractor.render(table_to_cam @ dpose, intr), -2 - k))
        pose_gt = None
        if with_object:
            pose_gt = table_to_cam @ obj_to_table
            layers.append((self._object.render(pose_gt, intr), 0))
        h, w = intr.shape
        depth = np.zeros((h, w), np.float32)
        albedo = np.zeros((h, w, 3), np.uint8)
        label = np.full((h, w), -1, np.int32)
        for r, lab in layers:
            closer = r.mask & ((depth == 0) | (r.depth_mm < depth))
            depth[closer] = r.depth_mm[closer]
            albedo[closer] = r.rgb[closer]
            label[closer] = lab
        _, normals, ok = depth_normals(depth, intr, (0, 0, w, h), max_jump_mm=50.0)
        light = np.array([-0.3, -0.5, -1.0])
        light /= np.linalg.norm(light)
        shade = np.where(ok, 0.35 + 0.65 * np.clip(normals @ light, 0, 1), 0.7)
        gain = np.array([1.0, 0.95, 0.85]) * rng.uniform(0.85, 1.1)
        rgb: np.ndarray = albedo * shade[..., None] * gain + rng.normal(0, 2.0, (h, w, 3))
        rgb = cv2.GaussianBlur(np.clip(rgb, 0, 255).astype(np.float32), (3, 3), 0.6)
        noisy = depth + rng.normal(0, depth_noise_mm, depth.shape).astype(np.float32) * (depth > 0)
        frame = RGBDFrame(np.clip(rgb + 0.5, 0, 255).astype(np.uint8), noisy.astype(np.float32), intr)
        vis = label == 0
        box = None
        if vis.any():
            vs, us = np.nonzero(vis)
            box = (int(us.min()), int(vs.min()), int(us.max()) + 1, int(vs.max()) + 1)
        return SyntheticScene(frame, self.model, pose_gt, box, vis, table_to_cam)


class MotorSceneSimulator:
    """Views of the synthetic axial-flux motor from :mod:`twinspect.synth`'s camera simulator (not the twin)."""

    def __init__(self) -> None:
        from twinspect.synth.motor import assemble, motor_parts

        self.model = assemble(motor_parts())

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def scene(self, seed: int, with_object: bool = True, depth_noise_mm: float = 0.2, distractors: int = 2,
              **_) -> SyntheticScene:
        from twinspect.synth.dataset import SynthConfig, simulate_view
        from twinspect.synth.sensors import SensorConfig

        n = (distractors, distractors)
        cfg = SynthConfig(seed=0, sensor=SensorConfig(sigma_mm=depth_noise_mm), n_distractors=n)
        frame, pose_gt, label, w2c = simulate_view(seed, cfg, with_object=with_object)
        vis = label >= 0
        box = None
        if vis.any():
            vs, us = np.nonzero(vis)
            box = (int(us.min()), int(vs.min()), int(us.max()) + 1, int(vs.max()) + 1)
        return SyntheticScene(frame, self.model, pose_gt, box, vis, w2c)


def synthetic_scene(seed: int, with_object: bool = True, depth_noise_mm: float = 0.2, distractors: int = 0,
                    simulator=None) -> SyntheticScene:
    """A synthetic motor scene for ``seed`` (see :class:`MotorSceneSimulator`); pass a simulator to reuse it."""
    sim = simulator if simulator is not None else MotorSceneSimulator()
    return sim.scene(seed, with_object, depth_noise_mm, distractors)
