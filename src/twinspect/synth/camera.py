"""A simulated RGB-D camera, independent of the twin renderer: Embree ray casting with lit shading and sensor noise.

Colour: albedo x (ambient + diffuse with cast shadows) + Blinn-Phong specular, per-waypoint random light
direction and intensity, white-balance and exposure jitter, Gaussian RGB noise. Depth: camera-space Z turned into
what a sensor reports by :func:`~twinspect.synth.sensors.sense_depth` (noise growing with range, quantisation,
bleeding or flying edges, projector shadows, dropouts), after a :class:`~twinspect.synth.sensors.SensorConfig`
profile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.pose import Pose
from twinspect.synth.sensors import SensorConfig, sense_depth

__all__ = ["Material", "SceneMesh", "SensorConfig", "SimScene", "SimShot", "look_at", "VGA", "TWO_MP"]

VGA = CameraIntrinsics(572.4, 573.6, 319.5, 239.5, 640, 480)
TWO_MP = CameraIntrinsics(1430.0, 1430.0, 799.5, 599.5, 1600, 1200)


@dataclass(frozen=True)
class Material:
    albedo: tuple[int, int, int]
    specular: float = 0.15
    shininess: float = 30.0
    texture: bool = False  # procedural wood-like grain (tables)


@dataclass(frozen=True, eq=False)
class SceneMesh:
    """A triangle mesh in the world frame (mm) with a material and a label (part index or -1)."""

    vertices_mm: np.ndarray
    faces: np.ndarray
    material: Material
    label: int = -1


@dataclass(frozen=True, eq=False)
class SimShot:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_mm: np.ndarray  # (H, W) float32, 0 = no return
    label: np.ndarray  # (H, W) int16: mesh label of the first hit (-1 table/distractors/none)
    z_mm: np.ndarray  # (H, W) float32 noiseless Z of the first hit (0 = none)


def look_at(eye_mm, target_mm, up=(0.0, 0.0, 1.0), roll_rad: float = 0.0) -> Pose:
    """World-to-camera pose (OpenCV camera: x right, y down, z forward) of a camera at ``eye`` looking at
    ``target``, the image's down direction towards ``-up``, turned by ``roll_rad`` about the viewing axis."""
    eye, target, up = (np.asarray(x, np.float64) for x in (eye_mm, target_mm, up))
    z = target - eye
    z /= np.linalg.norm(z)
    down = -up - np.dot(-up, z) * z
    if np.linalg.norm(down) < 1e-6:
        down = np.array([0.0, 1.0, 0.0]) - z[1] * z
    y = down / np.linalg.norm(down)
    x = np.cross(y, z)
    if roll_rad:
        c, s = np.cos(roll_rad), np.sin(roll_rad)
        x, y = c * x + s * y, -s * x + c * y
    R_c2w = np.stack([x, y, z], axis=1)
    return Pose(R_c2w.T, -R_c2w.T @ eye)


class SimScene:
    """One physical configuration (meshes in the world frame), imaged from any camera pose."""

    def __init__(self, meshes: list[SceneMesh]) -> None:
        import open3d as o3d

        self._o3d = o3d
        self._scene = o3d.t.geometry.RaycastingScene(nthreads=1)
        self._materials: list[Material] = []
        self._labels: list[int] = []
        # open3d's stub makes Tensor's dtype and device required; at runtime they default to the array's / CPU
        tensor = o3d.core.Tensor
        for m in meshes:
            self._scene.add_triangles(tensor(np.asarray(m.vertices_mm, np.float32)),  # type: ignore[call-overload]
                                      tensor(np.asarray(m.faces, np.uint32)))  # type: ignore[call-overload]
            self._materials.append(m.material)
            self._labels.append(m.label)
        self._albedo = np.array([m.albedo for m in self._materials], np.float32) / 255.0
        self._spec = np.array([[m.specular, m.shininess] for m in self._materials], np.float32)
        self._tex = np.array([m.texture for m in self._materials])
        self._label_of = np.array(self._labels + [-1], np.int16)

    def _cast(self, w2c: Pose, intr: CameraIntrinsics):
        rays_c = intr.pixel_rays().reshape(-1, 3)
        R_c2w = w2c.R.T
        origin = (-R_c2w @ w2c.t_mm).astype(np.float32)
        dirs = (rays_c @ R_c2w.T).astype(np.float32)
        rays = np.concatenate([np.broadcast_to(origin, dirs.shape), dirs], axis=1)
        ans = self._scene.cast_rays(self._o3d.core.Tensor(rays))  # type: ignore[call-overload]  # stub: see __init__
        t = ans["t_hit"].numpy()
        gid = ans["geometry_ids"].numpy().astype(np.int64)
        n = ans["primitive_normals"].numpy()
        hit = np.isfinite(t)
        gid = np.where(hit, gid, len(self._materials))
        return origin, dirs, t, gid, n, hit

    def _projector_shadow(self, w2c: Pose, pts: np.ndarray, n: np.ndarray, hit: np.ndarray, baseline_mm: float
                          ) -> np.ndarray | None:
        """(H*W,) -> (H, W) bool: hit points that a projector ``baseline_mm`` along the camera's x axis cannot see
        (structured light and stereo have no depth there); None without a baseline."""
        if baseline_mm <= 0 or not hit.any():
            return None
        R_c2w = w2c.R.T
        projector = (R_c2w @ (np.array([baseline_mm, 0.0, 0.0]) - w2c.t_mm)).astype(np.float32)
        idx = np.flatnonzero(hit)
        start = pts[idx] + n[idx] * 0.3
        rays = np.concatenate([start, projector[None, :] - start], axis=1).astype(np.float32)
        tensor = self._o3d.core.Tensor(rays)  # type: ignore[call-overload]  # the stub wants dtype and device
        occ = self._scene.test_occlusions(tensor, tnear=1e-3, tfar=1.0).numpy()
        out = np.zeros(len(hit), bool)
        out[idx[occ]] = True
        return out.reshape(self._shape)

    def geometry(self, w2c: Pose, intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """Noiseless (Z mm, label) maps of the first hits: for ground-truth masks."""
        _, _, t, gid, _, hit = self._cast(w2c, intr)
        z = np.where(hit, t, 0).astype(np.float32).reshape(intr.shape)
        return z, self._label_of[gid].reshape(intr.shape)

    def shoot(self, w2c: Pose, intr: CameraIntrinsics, rng: np.random.Generator,
              sensor: SensorConfig = SensorConfig()) -> SimShot:
        """Image the scene: lit colour and noisy depth from camera pose ``w2c`` (world-to-camera)."""
        o3d = self._o3d
        h, w = intr.shape
        self._shape = (h, w)
        origin, dirs, t, gid, n, hit = self._cast(w2c, intr)
        view = -dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        flip = np.sum(n * view, axis=1) < 0
        n[flip] *= -1
        # light: random direction above the table, intensity, ambient
        el = np.deg2rad(rng.uniform(35, 80))
        az = rng.uniform(0, 2 * np.pi)
        light = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], np.float32)
        intensity = rng.uniform(0.65, 1.05)
        ambient = rng.uniform(0.25, 0.4)
        pts = np.where(hit[:, None], origin + dirs * np.where(hit, t, 0)[:, None], 0).astype(np.float32)
        ndl = np.clip(n @ light, 0, None)
        lit = hit & (ndl > 0)
        shadow = np.ones(len(t), np.float32)
        if lit.any():
            srays = np.concatenate([pts[lit] + n[lit] * 0.3, np.broadcast_to(light, (lit.sum(), 3))], axis=1)
            occ = self._scene.test_occlusions(o3d.core.Tensor(srays.astype(np.float32))).numpy()
            shadow[np.flatnonzero(lit)[occ]] = 0.0
        albedo = self._albedo[np.minimum(gid, len(self._materials) - 1)]
        tex = hit & self._tex[np.minimum(gid, len(self._materials) - 1)]
        if tex.any():
            grain = 0.9 + 0.08 * np.sin(pts[tex, 0] * 0.21 + 3 * np.sin(pts[tex, 1] * 0.013)) \
                + 0.03 * np.sin(pts[tex, 1] * 0.9)
            albedo[tex] *= grain[:, None]
        half = light[None, :] + view
        half /= np.linalg.norm(half, axis=1, keepdims=True)
        ks = self._spec[np.minimum(gid, len(self._materials) - 1)]
        spec = ks[:, 0] * np.clip(np.sum(n * half, axis=1), 0, None) ** ks[:, 1]
        color = albedo * (ambient + intensity * ndl * shadow)[:, None] + (intensity * spec * shadow)[:, None]
        background = np.array([0.12, 0.12, 0.13], np.float32)
        color[~hit] = background
        wb = 1 + rng.uniform(-sensor.white_balance_jitter, sensor.white_balance_jitter, 3)
        exposure = 1 + rng.uniform(-sensor.exposure_jitter, sensor.exposure_jitter)
        color = color * wb * exposure * 255.0 + rng.normal(0, sensor.rgb_noise_sigma, color.shape)
        rgb = np.clip(np.rint(color), 0, 255).astype(np.uint8).reshape(h, w, 3)

        z = np.where(hit, t, 0).astype(np.float32).reshape(h, w)  # unit-z rays: t is camera Z
        cos_inc = np.abs(np.sum(n * view, axis=1)).reshape(h, w)
        lum = (albedo @ np.array([0.2126, 0.7152, 0.0722], np.float32)).reshape(h, w)
        shadowed = self._projector_shadow(w2c, pts, n, hit, sensor.projector_baseline_mm)
        depth = sense_depth(z, cos_inc, lum, (intensity * spec).reshape(h, w), shadowed, rng, sensor)
        label = self._label_of[gid].reshape(h, w)
        return SimShot(rgb, depth, label, z)
