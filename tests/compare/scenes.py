"""A small axial-flux-motor-like assembly and simulated camera frames of modified copies of it (seeded)."""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numpy as np

from twinspect.cad import Part, TwinModel, primitive_mesh
from twinspect.cad.assembly import BoxPrimitive, CylinderPrimitive
from twinspect.compare import linear_to_srgb, srgb_to_linear
from twinspect.core import CameraIntrinsics, Pose, RGBDFrame
from twinspect.render import Render, create_renderer

PLATE_RADIUS_MM = 75.0
PLATE_HEIGHT_MM = 8.0
COIL_SIZE_MM = (24.0, 16.0, 14.0)  # radial, tangential, height
COIL_RADIUS_MM = 55.0
N_COILS = 12
PLATE_COLOR = (90, 90, 95)
TABLE_COLOR = (150, 140, 120)
COIL_COLORS = tuple(
    tuple(int(round(255 * c)) for c in colorsys.hsv_to_rgb(i / N_COILS, 0.75, 0.85)) for i in range(N_COILS)
)
CAMERA = CameraIntrinsics(fx=1000.0, fy=1000.0, cx=319.5, cy=239.5, width=640, height=480)
TILT_DEG = 25.0


def camera_pose() -> Pose:
    """Model-to-camera pose: the camera 450 mm from the assembly's origin, looking down, tilted by 25 deg."""
    flip = np.diag([1.0, -1.0, -1.0])  # model z (up) towards the camera
    a = np.deg2rad(TILT_DEG)
    tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return Pose(tilt @ flip, [0.0, 0.0, 450.0])


def _rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def _box(size, center, rot=None):
    v, f = primitive_mesh(BoxPrimitive(kind="box", size_mm=list(size)))
    if rot is not None:
        v = v @ np.asarray(rot).T
    return v + np.asarray(center, float), f


def _item(part: Part, meshes, color):
    vs, fs, off = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    v = np.concatenate(vs)
    return part, v, np.concatenate(fs), np.tile(np.asarray(color, np.uint8), (len(v), 1))


def coil_center(i: int, radial_shift_mm: float = 0.0) -> np.ndarray:
    rot = _rot_z(30.0 * i)
    return rot @ np.array([COIL_RADIUS_MM + radial_shift_mm, 0.0, PLATE_HEIGHT_MM + COIL_SIZE_MM[2] / 2])


@dataclass
class Mods:
    """How the real assembly differs from its twin."""

    removed: tuple[int, ...] = ()
    radial_shift_mm: dict[int, float] = field(default_factory=dict)
    colors: dict[int, tuple[int, int, int]] = field(default_factory=dict)
    slot_coil: int | None = None  # a slot_width_mm wide, 10 mm deep slot across this coil
    slot_width_mm: float = 2.0
    rotation_deg: dict[int, float] = field(default_factory=dict)  # extra yaw of a coil about its centre
    top_box_coil: int | None = None  # a 16 x 16 x 15 mm box on top of this coil
    boxes: list[tuple[tuple[float, float, float], np.ndarray, tuple[int, int, int]]] = field(default_factory=list)


def motor_items(mods: Mods | None = None):
    mods = mods or Mods()
    v, f = primitive_mesh(CylinderPrimitive(kind="cylinder", radius_mm=PLATE_RADIUS_MM, height_mm=PLATE_HEIGHT_MM))
    items = [_item(Part(0, "base_plate", "plate", PLATE_COLOR), [(v + [0, 0, PLATE_HEIGHT_MM / 2], f)], PLATE_COLOR)]
    for i in range(N_COILS):
        if i in mods.removed:
            continue
        color = mods.colors.get(i, COIL_COLORS[i])
        part = Part(len(items), f"coil_{i:02d}", f"coil_{chr(ord('A') + i)}", COIL_COLORS[i])
        rot = _rot_z(30.0 * i + mods.rotation_deg.get(i, 0.0))
        c = coil_center(i, mods.radial_shift_mm.get(i, 0.0))
        if mods.slot_coil == i:
            sx, sy, sz = COIL_SIZE_MM
            gap, depth = mods.slot_width_mm, 10.0
            half = (sx - gap) / 2
            bottom = c + rot @ [0, 0, -(sz / 2) + (sz - depth) / 2]
            meshes = [_box((sx, sy, sz - depth), bottom, rot)]
            for sgn in (-1, 1):
                top = c + rot @ [sgn * (gap / 2 + half / 2), 0, sz / 2 - depth / 2]
                meshes.append(_box((half, sy, depth), top, rot))
        else:
            meshes = [_box(COIL_SIZE_MM, c, rot)]
        items.append(_item(part, meshes, color))
    return items


def motor_model() -> TwinModel:
    """The twin: a plate (part 0) and 12 coils (parts 1..12), each its own type and colour."""
    return TwinModel.merge(motor_items(), name="motor", symmetry_order=1)


def scene_model(mods: Mods) -> TwinModel:
    """The real scene: the modified assembly, extra boxes and a table under it."""
    items = motor_items(mods)
    if mods.top_box_coil is not None:
        c = coil_center(mods.top_box_coil) + [0, 0, COIL_SIZE_MM[2] / 2 + 7.5]
        items.append(_item(Part(len(items), "lump", "lump", (200, 120, 60)),
                           [_box((16, 16, 15), c, _rot_z(30.0 * mods.top_box_coil))], (200, 120, 60)))
    for n, (size, center, color) in enumerate(mods.boxes):
        items.append(_item(Part(len(items), f"box_{n}", "box", color), [_box(size, center)], color))
    half = 400.0
    tv = np.array([[-half, -half, -0.2], [half, -half, -0.2], [half, half, -0.2], [-half, half, -0.2]])
    items.append(_item(Part(len(items), "table", "table", TABLE_COLOR), [(tv, np.array([[0, 1, 2], [0, 2, 3]]))],
                       TABLE_COLOR))
    items = [(Part(i, p.name, p.type, p.color_rgb), v, f, c) for i, (p, v, f, c) in enumerate(items)]
    return TwinModel.merge(items, name="scene")


def occluder_box(coil: int, fraction: float = 0.35, size=(40.0, 40.0, 10.0), color=(30, 30, 30)):
    """A box on the line of sight from the camera to ``coil``, ``fraction`` of the way to the camera."""
    pose = camera_pose()
    cam_center = -pose.R.T @ pose.t_mm
    c = coil_center(coil)
    return (size, c + fraction * (cam_center - c), color)


def simulate_frame(scene: TwinModel, rng: np.random.Generator, gain=None, depth_noise_mm: float = 0.2,
                   rgb_noise: float = 2.0, highlight: float = 0.0) -> RGBDFrame:
    """Render ``scene`` at the true pose as a camera would see it: depth noise, white balance, shading, noise.

    ``highlight`` adds a neutral specular sheen (in display values, 1 = white) before the 8-bit clip.
    """
    with create_renderer(scene) as r:
        out = r.render(camera_pose(), CAMERA)
    depth = out.depth_mm.copy()
    have = depth > 0
    depth[have] += rng.normal(0.0, depth_noise_mm, int(have.sum())).astype(np.float32)
    gain = rng.uniform(0.8, 1.2, 3) if gain is None else np.asarray(gain, float)
    h, w = CAMERA.shape
    shade = 1.0 + 0.05 * np.linspace(-1, 1, w)[None, :] * np.ones((h, 1))  # gentle light fall-off
    lin = srgb_to_linear(out.rgb) * gain[None, None, :] * shade[..., None]
    rgb = 255.0 * (linear_to_srgb(lin) + highlight) + rng.normal(0.0, rgb_noise, lin.shape)
    return RGBDFrame(np.clip(np.round(rgb), 0, 255).astype(np.uint8), np.maximum(depth, 0), CAMERA)


def estimated_pose(error_mm: float = 0.3, error_deg: float = 0.03) -> Pose:
    """The true pose with a small error (the pose estimator's), model-to-camera."""
    true = camera_pose()
    d = Pose.from_rotvec(np.deg2rad([error_deg, 0.0, error_deg]), [error_mm, -0.5 * error_mm, 0.0])
    return Pose(d.R @ true.R, d.R @ true.t_mm + d.t_mm)


def twin_render(model: TwinModel, pose: Pose | None = None) -> Render:
    with create_renderer(model) as r:
        return r.render(pose or estimated_pose(), CAMERA)
