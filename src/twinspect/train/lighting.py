"""Lighting of the domain-randomised renders: ambient + Lambert + Blinn-Phong from depth normals under a random
light, cast shadows on the support plane, colour gains, gamma, blur and noise (see
:class:`~twinspect.train.randomize.DomainRandomizer`)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from twinspect.core.camera import CameraIntrinsics
from twinspect.core.pose import Pose
from twinspect.train.textures import value_noise

if TYPE_CHECKING:
    from twinspect.train.randomize import RandomizationConfig

__all__ = ["shade", "cast_shadow"]


def _normals(depth: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-facing unit normals (H, W, 3) float32 from central differences of the point map, and their validity."""
    P = rays * depth[..., None]
    du = np.zeros_like(P)
    dv = np.zeros_like(P)
    du[:, 1:-1] = P[:, 2:] - P[:, :-2]
    dv[1:-1] = P[2:] - P[:-2]
    n = np.empty_like(P)
    n[..., 0] = du[..., 1] * dv[..., 2] - du[..., 2] * dv[..., 1]
    n[..., 1] = du[..., 2] * dv[..., 0] - du[..., 0] * dv[..., 2]
    n[..., 2] = du[..., 0] * dv[..., 1] - du[..., 1] * dv[..., 0]
    norm = np.sqrt(np.einsum("ijk,ijk->ij", n, n))
    jump = np.maximum(np.abs(du[..., 2]), np.abs(dv[..., 2])) < 0.1 * depth
    valid = (depth > 0) & (norm > 1e-12) & jump
    sign = np.where(np.einsum("ijk,ijk->ij", n, P) > 0, -1.0, 1.0).astype(np.float32)
    n *= (sign / np.maximum(norm, 1e-12))[..., None]
    return n, valid


def shade(rng: np.random.Generator, albedo: np.ndarray, depth: np.ndarray, label: np.ndarray, w2c: Pose | None,
          intr: CameraIntrinsics, rays: np.ndarray, view: np.ndarray, cfg: RandomizationConfig) -> np.ndarray:
    """Light the albedo: ambient + Lambert + Blinn-Phong from depth normals, shadows, gains, blur, noise.

    ``albedo`` (H, W, 3) float32 0-255, ``depth`` (H, W) mm, ``label`` (H, W) 0 background / 1 support plane /
    >= 2 objects and distractors (the shadow casters), ``rays`` (H, W, 3) with z = 1 and ``view`` their unit
    vectors towards the camera. Returns the (H, W, 3) uint8 image.
    """
    h, w = depth.shape
    normals, valid = _normals(depth, rays)
    if w2c is not None:  # a light above the support plane, given in the camera frame
        el, az = np.deg2rad(rng.uniform(25, 90)), rng.uniform(0, 2 * np.pi)
        light = w2c.R @ np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    else:
        light = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), -rng.uniform(0.3, 1.5)])
    light = (light / np.linalg.norm(light)).astype(np.float32)
    ambient, diffuse = rng.uniform(0.2, 0.6), rng.uniform(0.4, 1.0)
    ndl = np.clip(normals @ light, 0, 1)
    gain = np.where(valid, ambient + diffuse * ndl, ambient + diffuse * 0.7).astype(np.float32)
    half = view + light
    half /= np.sqrt(np.einsum("ijk,ijk->ij", half, half))[..., None]
    ndh = np.clip(np.einsum("ijk,ijk->ij", normals, half), 0, 1)
    spec = np.float32(rng.uniform(0.0, 0.5)) * ndh ** np.float32(rng.uniform(8, 60))
    spec[~valid] = 0
    if w2c is not None and rng.random() < cfg.shadow_p:
        gain *= 1 - rng.uniform(0.3, 0.7) * cast_shadow(depth, label, rays, w2c, light, intr)
    gain[label == 0] = rng.uniform(0.6, 1.1)  # the background texture: its own brightness, unlit
    gain *= 1 + rng.uniform(0.0, 0.3) * (value_noise(rng, h, w, octaves=1, base_cells=2) - 0.5)
    tint = rng.uniform(0.85, 1.15, 3).astype(np.float32)
    img: np.ndarray = albedo * gain[..., None] * tint + 255.0 * spec[..., None]
    img = 255.0 * np.clip(img / 255.0 * rng.uniform(0.7, 1.3), 0, 1) ** rng.uniform(0.8, 1.25)
    if rng.random() < cfg.blur_p:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(*cfg.blur_sigma_px))
    elif rng.random() < 0.1:  # motion blur
        k = int(rng.integers(3, 9))
        kern: np.ndarray = np.zeros((k, k), np.float32)
        kern[k // 2] = 1.0 / k
        rot = cv2.getRotationMatrix2D(((k - 1) / 2, (k - 1) / 2), rng.uniform(0, 180), 1.0)
        kern = cv2.warpAffine(kern, rot, (k, k))
        img = cv2.filter2D(img, -1, (kern / max(float(kern.sum()), 1e-6)).astype(np.float32))
    sigma = rng.uniform(*cfg.noise_sigma)
    if sigma > 0:
        img += np.float32(sigma) * rng.standard_normal(img.shape, dtype=np.float32)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)

def cast_shadow(depth: np.ndarray, label: np.ndarray, rays: np.ndarray, w2c: Pose, light: np.ndarray,
            intr: CameraIntrinsics) -> np.ndarray:
    """(H, W) float32 soft shadow mask on the support plane: caster points projected along the light."""
    casters = label >= 2
    if not casters.any():
        return np.zeros(depth.shape, np.float32)
    pts = (rays * depth[..., None])[casters].astype(np.float64)
    n_cam = w2c.R[:, 2]  # plane normal (world z) in the camera
    height = (pts - w2c.t_mm) @ n_cam  # signed height above the plane (plane passes through world origin)
    cos = float(light @ n_cam)
    if cos <= 1e-3:
        return np.zeros(depth.shape, np.float32)
    on_plane = pts - (height / cos)[:, None] * light[None, :]
    ok = on_plane[:, 2] > 1e-3
    uv = intr.project(on_plane[ok])
    u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    m: np.ndarray = np.zeros(depth.shape, np.uint8)
    m[v[inside], u[inside]] = 255
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    soft = cv2.GaussianBlur(m.astype(np.float32) / 255.0, (0, 0), 1.5)
    return np.where(label == 1, soft, 0).astype(np.float32)
