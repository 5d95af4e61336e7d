"""Domain-randomised training images of CAD models, rendered by the twin renderer (paper §3.1, offline phase).

One image: a random pinhole camera; the model either resting on a textured support plane (random yaw, camera
elevation, distance and roll) or floating at a random orientation in front of a random background; distractor
shapes (boxes, cylinders, spheres of random colours) around or in front of it; per-part colour jitter;
Lambert + Blinn-Phong shading from depth normals under a random light, cast shadows on the plane, colour
gains, gamma, blur and noise. The label is the exact box of the model's visible pixels (the renderer's mask).

With several models (one class each) an image holds a random subset of them, standing side by side on the
plane (touching, hiding each other) or floating: each one is the others' distractor, as in real clutter, and
each is labelled whose visible share is at least ``label_min_visible``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from twinspect.cad.model import Part, TwinModel
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.errors import TwinspectError
from twinspect.core.pose import Pose
from twinspect.train.lighting import shade
from twinspect.train.textures import random_color, random_texture

__all__ = ["RandomizationConfig", "SampleObject", "SyntheticSample", "DomainRandomizer", "distractor_models",
           "mask_box"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges of the domain randomisation (uniform unless said otherwise).

    Parameters
    ----------
    width, height : int
        Render size in pixels.
    hfov_deg : (2,) float
        Horizontal field of view, degrees.
    object_size : (2,) float
        Apparent model diameter as a fraction of the image's short side (log-uniform).
    plane_p : float
        Probability that the model rests on a support plane (its model z axis up); otherwise it floats freely.
    elevation_deg : (2,) float
        Camera elevation above the support plane, degrees.
    roll_deg : float
        Camera roll, uniform in ``[-roll_deg, roll_deg]``.
    centre_spread : float
        The model's centre lands at a pixel uniform within this fraction of the image around its centre.
    distractors : (2,) int
        Number of distractor shapes, inclusive.
    negative_p : float
        Probability of an image without any model (empty label).
    min_visible : float
        Distractors are dropped while a model's visible fraction would fall below this.
    label_min_visible : float
        With several models, a model is labelled when at least this share of its in-image pixels is visible
        (the others, hidden by their neighbours, are left out of the label).
    models_p : float
        With several models, the probability that an image shows all of them (otherwise a uniform number).
    recolor_p : float
        Probability of repainting one random part in a random colour (colour / type defects look like this).
    part_gain : float
        Per-part albedo gain jitter, uniform in ``[1 - part_gain, 1 + part_gain]``.
    shadow_p, blur_p : float
        Probabilities of cast shadows (support plane only) and of a Gaussian blur.
    blur_sigma_px : (2,) float
    noise_sigma : (2,) float
        Gaussian pixel noise, 0-255 units.
    """

    width: int = 640
    height: int = 480
    hfov_deg: tuple[float, float] = (40.0, 75.0)
    object_size: tuple[float, float] = (0.12, 0.9)
    plane_p: float = 0.75
    elevation_deg: tuple[float, float] = (15.0, 90.0)
    roll_deg: float = 25.0
    centre_spread: float = 0.8
    distractors: tuple[int, int] = (0, 6)
    negative_p: float = 0.05
    min_visible: float = 0.6
    label_min_visible: float = 0.15
    models_p: float = 0.5
    recolor_p: float = 0.2
    part_gain: float = 0.15
    shadow_p: float = 0.7
    blur_p: float = 0.5
    blur_sigma_px: tuple[float, float] = (0.3, 1.5)
    noise_sigma: tuple[float, float] = (0.0, 8.0)

    def __post_init__(self) -> None:
        if self.width < 32 or self.height < 32:
            raise TwinspectError(f"render size must be at least 32x32 px, got {self.width}x{self.height}")
        lo, hi = self.object_size
        if not 0 < lo <= hi:
            raise TwinspectError(f"object_size must be 0 < lo <= hi (fractions of the image), got {self.object_size}")
        if not 0 < self.hfov_deg[0] <= self.hfov_deg[1] < 170:
            raise TwinspectError(f"hfov_deg must lie in (0, 170) degrees, got {self.hfov_deg}")
        if self.distractors[0] < 0 or self.distractors[1] < self.distractors[0]:
            raise TwinspectError(f"distractors must be (min, max) with 0 <= min <= max, got {self.distractors}")
        for name in ("negative_p", "min_visible", "label_min_visible", "models_p", "plane_p"):
            if not 0.0 <= float(getattr(self, name)) <= 1.0:
                raise TwinspectError(f"{name} must be a fraction in [0, 1], got {getattr(self, name)!r}")


@dataclass(frozen=True)
class SampleObject:
    """One labelled model in a training image.

    Attributes
    ----------
    class_id : int
        Index of the model in the randomizer's list.
    box_xyxy : tuple of 4 int
        Box of the model's visible pixels ``(x0, y0, x1, y1)``, end exclusive.
    visible_fraction : float
        Visible / unoccluded in-image model pixels (1 without occluders).
    pose : Pose
        Model-to-camera pose (mm).
    """

    class_id: int
    box_xyxy: tuple[int, int, int, int]
    visible_fraction: float
    pose: Pose


@dataclass(frozen=True, eq=False)
class SyntheticSample:
    """One training image.

    Attributes
    ----------
    rgb : (H, W, 3) uint8
    objects : tuple of SampleObject
        The labelled models (empty for a negative image).
    intrinsics : CameraIntrinsics
    """

    rgb: np.ndarray
    objects: tuple[SampleObject, ...]
    intrinsics: CameraIntrinsics

    @property
    def box_xyxy(self) -> tuple[int, int, int, int] | None:
        """The first labelled model's box (the model's, with one model); None when none is labelled."""
        return self.objects[0].box_xyxy if self.objects else None

    @property
    def visible_fraction(self) -> float:
        return self.objects[0].visible_fraction if self.objects else 0.0

    @property
    def pose(self) -> Pose | None:
        return self.objects[0].pose if self.objects else None


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """Box ``(x0, y0, x1, y1)`` (end exclusive) of the true pixels of an (H, W) mask; None when empty."""
    cols, rows = np.flatnonzero(mask.any(0)), np.flatnonzero(mask.any(1))
    if not len(cols):
        return None
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def _white_model(vertices, faces, name: str) -> TwinModel:
    v = np.asarray(vertices, np.float32)
    white = (255, 255, 255)
    return TwinModel(v, np.asarray(faces), np.full((len(v), 3), 255, np.uint8), np.zeros(len(faces), np.int16),
                     (Part(0, name, name, white),), name=name)


def distractor_models(diameter_mm: float, rng: np.random.Generator, n: int = 12) -> list[TwinModel]:
    """``n`` white boxes, cylinders and spheres sized 5-60 % of ``diameter_mm``, base at z = 0, centred in x, y."""
    import trimesh

    out = []
    for k in range(n):
        kind = k % 3
        if kind == 0:
            ext = rng.uniform(0.05, 0.6, 3) * diameter_mm
            m = trimesh.creation.box(extents=ext)
        elif kind == 1:
            r, h = rng.uniform(0.04, 0.3) * diameter_mm, rng.uniform(0.05, 0.6) * diameter_mm
            m = trimesh.creation.cylinder(radius=r, height=h, sections=32)
        else:
            m = trimesh.creation.icosphere(subdivisions=2, radius=rng.uniform(0.04, 0.25) * diameter_mm)
        v = np.asarray(m.vertices, np.float64)
        v[:, 2] -= v[:, 2].min()
        out.append(_white_model(v, np.asarray(m.faces), f"distractor_{k:02d}"))
    return out


def _plane_model(half_mm: float) -> TwinModel:
    v = [[-half_mm, -half_mm, 0], [half_mm, -half_mm, 0], [half_mm, half_mm, 0], [-half_mm, half_mm, 0]]
    return _white_model(v, np.array([[0, 1, 2], [0, 2, 3]]), "support_plane")


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _align_z_to(d: np.ndarray) -> np.ndarray:
    """Rotation taking the optical axis (0, 0, 1) to the unit vector ``d`` (shortest arc)."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, d)
    s, c = np.linalg.norm(axis), float(np.dot(z, d))
    if s < 1e-12:
        return np.eye(3)
    return cv2.Rodrigues(axis / s * np.arctan2(s, c))[0]


def _look_at(eye, target, roll: float) -> Pose:
    """World-to-camera pose (OpenCV axes) at ``eye`` looking at ``target``, world z up, rolled by ``roll`` rad."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:  # looking straight down
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = _rot_z(roll) @ np.stack([x, y, z])
    return Pose(R, -R @ eye)


class DomainRandomizer:
    """Renders domain-randomised images of one or several models; holds one renderer per mesh (reuse it).

    Parameters
    ----------
    model : TwinModel or sequence of TwinModel
        The objects to detect, one class each (class id = position); model z is "up" on the support plane.
    config : RandomizationConfig, optional
    backend : str
        Render backend (see :func:`twinspect.render.create_renderer`).
    seed : int
        Fixes the distractor shapes (the images draw from the generator passed to :meth:`sample`).
    """

    def __init__(self, model: TwinModel | Sequence[TwinModel], config: RandomizationConfig | None = None,
                 backend: str = "moderngl", seed: int = 0) -> None:
        from twinspect.render import create_renderer

        self.models = [model] if isinstance(model, TwinModel) else list(model)
        if not self.models:
            raise TwinspectError("DomainRandomizer needs at least one model")
        self.model = self.models[0]
        self.config = config if config is not None else RandomizationConfig()
        diameters = [float(m.diameter_mm) for m in self.models]
        self._diameter = float(np.median(diameters))
        self._objects = [create_renderer(m, backend) for m in self.models]
        self._plane = create_renderer(_plane_model(40.0 * max(diameters)), backend)
        shapes = distractor_models(self._diameter, np.random.default_rng([seed, 2718]))
        self._distractors = [create_renderer(m, backend) for m in shapes]
        self._rays: dict[tuple[float, float, float, float, int, int], tuple[np.ndarray, np.ndarray]] = {}

    def close(self) -> None:
        for r in (*self._objects, self._plane, *self._distractors):
            r.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ camera and placement
    def _camera(self, rng: np.random.Generator) -> CameraIntrinsics:
        cfg = self.config
        w, h = cfg.width, cfg.height
        fx = (w / 2) / np.tan(np.deg2rad(rng.uniform(*cfg.hfov_deg)) / 2)
        fy = fx * rng.uniform(0.98, 1.02)
        cx = (w - 1) / 2 + rng.uniform(-0.03, 0.03) * w
        cy = (h - 1) / 2 + rng.uniform(-0.03, 0.03) * h
        return CameraIntrinsics(fx, fy, cx, cy, w, h)

    def _distance(self, rng: np.random.Generator, intr: CameraIntrinsics, diameter: float) -> float:
        lo, hi = self.config.object_size
        frac = np.exp(rng.uniform(np.log(lo), np.log(hi)))
        return float(intr.fx * diameter / (frac * min(intr.width, intr.height)))

    def _recentre(self, rng: np.random.Generator, intr: CameraIntrinsics) -> Pose:
        """A camera rotation that moves the optical axis' image point to a random pixel."""
        s = self.config.centre_spread / 2
        u = rng.uniform(0.5 - s, 0.5 + s) * intr.width
        v = rng.uniform(0.5 - s, 0.5 + s) * intr.height
        d = np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
        return Pose(_align_z_to(d / np.linalg.norm(d)), np.zeros(3))

    def _chosen(self, rng: np.random.Generator) -> list[int]:
        """Which models one image shows (all of one; with several, all or a uniform number), in random order."""
        n = len(self.models)
        if n == 1:
            return [0]
        k = n if rng.random() < self.config.models_p else int(rng.integers(1, n + 1))
        return [int(i) for i in rng.permutation(n)[:k]]

    def _on_plane(self, rng: np.random.Generator, chosen: list[int]) -> list[np.ndarray]:
        """Plane positions (x, y mm) of the chosen models: side by side, their footprint circles 60-100 % apart."""
        radii = []
        for i in chosen:
            lo, hi = self.models[i].bounds_mm
            radii.append(0.5 * float(np.hypot(*(hi - lo)[:2])))
        spots = [np.zeros(2)]
        for j in range(1, len(chosen)):
            spread = 1.2 * float(np.sqrt(np.sum(np.square(radii[: j + 1]))))
            best, best_gap = spots[0], -np.inf
            for _ in range(30):
                a, r = rng.uniform(0, 2 * np.pi), spread * np.sqrt(rng.random())
                xy = np.array([r * np.cos(a), r * np.sin(a)])
                gap = min(np.linalg.norm(xy - spots[m]) / (radii[j] + radii[m]) for m in range(j))
                if gap >= rng.uniform(0.6, 1.0):
                    best = xy
                    break
                if gap > best_gap:
                    best, best_gap = xy, gap
            spots.append(best)
        return spots

    def _placements(self, rng: np.random.Generator, intr: CameraIntrinsics):
        """(world_to_camera or None, [(model index, object_to_camera)], distractor poses) for one image."""
        cfg = self.config
        chosen = self._chosen(rng)
        first = self.models[chosen[0]]
        D = float(first.diameter_mm) if len(self.models) == 1 else self._diameter
        dist = self._distance(rng, intr, D)
        shift = self._recentre(rng, intr)
        n_dis = int(rng.integers(cfg.distractors[0], cfg.distractors[1] + 1))
        if rng.random() < cfg.plane_p:
            objects = []
            for i, xy in zip(chosen, self._on_plane(rng, chosen), strict=True):
                lo, hi = self.models[i].bounds_mm
                centre = (lo + hi) / 2
                R = _rot_z(rng.uniform(0, 2 * np.pi))
                base = np.array([centre[0], centre[1], lo[2]])
                objects.append((i, Pose(R, np.array([xy[0], xy[1], 0.0]) - R @ base)))
            lo, hi = first.bounds_mm
            target = np.array([0.0, 0.0, (hi[2] - lo[2]) / 2])  # the first model's centre: in view
            el, az = np.deg2rad(rng.uniform(*cfg.elevation_deg)), rng.uniform(0, 2 * np.pi)
            eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            w2c = shift @ _look_at(eye, target, np.deg2rad(rng.uniform(-cfg.roll_deg, cfg.roll_deg)))
            dis = []
            for _ in range(n_dis):
                k = int(rng.integers(len(self._distractors)))
                a, r = rng.uniform(0, 2 * np.pi), rng.uniform(0.6, 2.5) * D * max(1.0, np.sqrt(len(chosen)))
                t_mm = np.array([r * np.cos(a), r * np.sin(a), 0.0])
                dis.append((k, w2c @ Pose(_rot_z(rng.uniform(0, 2 * np.pi)), t_mm)))
            return w2c, [(i, w2c @ o2w) for i, o2w in objects], dis
        objects = []
        for n, i in enumerate(chosen):
            lo, hi = self.models[i].bounds_mm
            R = _random_rotation(rng)
            if n == 0:
                o2c = shift @ Pose(R, np.array([0.0, 0.0, dist]) - R @ ((lo + hi) / 2))
            else:
                z = dist * rng.uniform(0.8, 1.5)
                u, v = rng.uniform(0, intr.width), rng.uniform(0, intr.height)
                p = z * np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
                o2c = Pose(R, p - R @ ((lo + hi) / 2))
            objects.append((i, o2c))
        dis = []
        for _ in range(n_dis):
            k = int(rng.integers(len(self._distractors)))
            z = dist * rng.uniform(0.5, 2.5)
            u, v = rng.uniform(0, intr.width), rng.uniform(0, intr.height)
            p = z * np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
            dis.append((k, Pose(_random_rotation(rng), p)))
        return None, objects, dis

    # ------------------------------------------------------------------ one image
    def sample(self, rng: np.random.Generator) -> SyntheticSample:
        """Render one randomised image; deterministic for the generator's state."""
        cfg = self.config
        intr = self._camera(rng)
        h, w = intr.shape
        w2c, objects, dis = self._placements(rng, intr)
        if rng.random() < cfg.negative_p:
            objects = []

        depth = np.zeros((h, w), np.float32)
        albedo = self._texture(rng, h, w)  # background behind everything
        label = np.zeros((h, w), np.int8)  # 0 background, 1 plane, 2 distractor, 3 object
        if w2c is not None:
            pr = self._plane.render(w2c, intr)
            tex = self._plane_texture(rng, pr.depth_mm, pr.mask, w2c, intr)
            depth[pr.mask] = pr.depth_mm[pr.mask]
            albedo[pr.mask] = tex[pr.mask]
            label[pr.mask] = 1

        renders = [self._objects[i].render(o2c, intr) for i, o2c in objects]
        obj_depth = np.zeros((h, w), np.float32)  # the objects' own z-buffer (they hide each other)
        for r in renders:
            closer = r.mask & ((obj_depth == 0) | (r.depth_mm < obj_depth))
            obj_depth[closer] = r.depth_mm[closer]
        areas = [max(int(r.mask.sum()), 1) for r in renders]
        occluded = [np.zeros((h, w), bool) for _ in renders]
        for k, pose in dis:
            if pose.t_mm[2] <= 0.05 * self._diameter:
                continue  # behind (or at) the camera
            r = self._distractors[k].render(pose, intr)
            if not r.mask.any():
                continue
            occ = [o | (r.mask & ob.mask & (r.depth_mm < ob.depth_mm)) for o, ob in zip(occluded, renders, strict=True)]
            if any(o.sum() > (1 - cfg.min_visible) * a for o, a in zip(occ, areas, strict=True)):
                continue
            occluded = occ
            col = random_color(rng, 20, 250)
            dal = np.broadcast_to(col, (h, w, 3))
            if rng.random() < 0.3:
                dal = dal * (0.6 + 0.4 * self._texture(rng, h, w) / 255.0)
            closer = r.mask & ((depth == 0) | (r.depth_mm < depth))
            depth[closer] = r.depth_mm[closer]
            albedo[closer] = dal[closer]
            label[closer] = 2

        found = []
        for (i, o2c), r, area in zip(objects, renders, areas, strict=True):
            oal = self._object_albedo(rng, self.models[i], r)
            closer = r.mask & (r.depth_mm <= obj_depth) & ((depth == 0) | (r.depth_mm <= depth))
            depth[closer] = r.depth_mm[closer]
            albedo[closer] = oal[closer]
            label[closer] = 3
            box, visible = mask_box(closer), float(closer.sum()) / area
            if box is not None and (len(self.models) == 1 or visible >= cfg.label_min_visible):
                found.append(SampleObject(i, box, visible, o2c))

        rays, view = self._pixel_rays(intr)
        rgb = shade(rng, albedo, depth, label, w2c, intr, rays, view, self.config)
        return SyntheticSample(rgb, tuple(found), intr)

    def _plane_texture(self, rng, depth, mask, w2c: Pose, intr: CameraIntrinsics) -> np.ndarray:
        """Albedo of the support plane: a random texture mapped in perspective through the plane coordinates."""
        size = 256
        tex = random_texture(rng, size, size, blend_p=0.3)
        rays = self._pixel_rays(intr)[0]
        R, t = w2c.R.astype(np.float32), w2c.t_mm.astype(np.float32)
        texel = np.float32(self._diameter * rng.uniform(0.004, 0.06))  # mm per texel
        maps = []
        for axis in (0, 1):  # world x, y of every pixel's plane point: (R^T (z * ray - t))[axis]
            c = R[:, axis]
            coord = (depth * (rays[..., 0] * c[0] + rays[..., 1] * c[1] + c[2]) - np.float32(t @ c)) / texel
            coord %= np.float32(size)
            coord[~mask] = 0
            maps.append(coord)
        mx, my = maps
        return cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)

    def _object_albedo(self, rng, model: TwinModel, render) -> np.ndarray:
        n = len(model.parts)
        g = self.config.part_gain
        gains = rng.uniform(1 - g, 1 + g, (n + 1, 3)).astype(np.float32) * np.float32(rng.uniform(1 - g, 1 + g))
        alb = render.rgb.astype(np.float32) * gains[render.part_id.astype(np.int64) + 1]
        if n > 1 and rng.random() < self.config.recolor_p:
            k = int(rng.integers(n))
            alb[render.part_id == k] = random_color(rng, 20, 250)
        return alb

    def _pixel_rays(self, intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) float32 rays with z = 1 and unit vectors towards the camera, for the last camera asked."""
        key = (intr.fx, intr.fy, intr.cx, intr.cy, intr.width, intr.height)
        if key not in self._rays:
            rays = intr.pixel_rays()
            view = -rays / np.sqrt(np.einsum("ijk,ijk->ij", rays, rays))[..., None]
            self._rays = {key: (rays, view)}  # one camera at a time: images draw new intrinsics
        return self._rays[key]

    @staticmethod
    def _texture(rng: np.random.Generator, h: int, w: int, **kwargs) -> np.ndarray:
        """A random texture drawn at half resolution and upsampled (they are smooth; 4x cheaper)."""
        small = random_texture(rng, max(h // 2, 8), max(w // 2, 8), **kwargs)
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
