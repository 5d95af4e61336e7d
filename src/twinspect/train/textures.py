"""Random procedural textures for domain randomisation: noise, gradients, checkers, stripes, random shapes.

Every function draws from the given ``numpy.random.Generator`` only, so a seed fixes the image.
"""

from __future__ import annotations

import cv2
import numpy as np

from twinspect.core.errors import ConfigError

__all__ = ["TEXTURE_KINDS", "random_color", "random_texture", "value_noise"]

TEXTURE_KINDS = ("noise", "gradient", "checker", "stripes", "shapes", "flat")


def random_color(rng: np.random.Generator, lo: int = 0, hi: int = 256) -> np.ndarray:
    """(3,) float32 RGB colour, uniform in [lo, hi)."""
    return rng.uniform(lo, hi, 3).astype(np.float32)


def value_noise(rng: np.random.Generator, h: int, w: int, octaves: int = 4,
                base_cells: int | None = None) -> np.ndarray:
    """(h, w) float32 fractal value noise in [0, 1]: random grids upsampled bicubically, octaves halving in size."""
    cells = base_cells if base_cells is not None else int(rng.integers(2, 9))
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for k in range(octaves):
        n = cells * 2**k
        grid = rng.random((max(2, n * h // max(h, w)) + 1, max(2, n * w // max(h, w)) + 1)).astype(np.float32)
        out += amp * cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= float(rng.uniform(0.35, 0.65))
    out /= total
    lo, hi = float(out.min()), float(out.max())
    return (out - lo) / (hi - lo + 1e-6)


def _colorize(t: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    return c0 + t[..., None] * (c1 - c0)


def _gradient(rng, h, w):
    a = rng.uniform(0, 2 * np.pi)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    t = np.cos(a) * xs / w + np.sin(a) * ys / h
    t = (t - t.min()) / (t.max() - t.min() + 1e-6)
    return _colorize(t, random_color(rng), random_color(rng))


def _checker(rng, h, w):
    cell = rng.uniform(6, max(8, min(h, w) / 3))
    a = rng.uniform(0, np.pi)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    u = (np.cos(a) * xs + np.sin(a) * ys) / cell
    v = (-np.sin(a) * xs + np.cos(a) * ys) / cell
    t = ((np.floor(u) + np.floor(v)) % 2).astype(np.float32)
    return _colorize(t, random_color(rng), random_color(rng))


def _stripes(rng, h, w):
    """Sinusoidal stripes, warped by noise (wood grain, brushed metal, fabric)."""
    period = rng.uniform(4, max(6, min(h, w) / 4))
    a = rng.uniform(0, np.pi)
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    warp = value_noise(rng, h, w, octaves=3) * rng.uniform(0, 3 * period)
    t = 0.5 + 0.5 * np.sin(2 * np.pi * ((np.cos(a) * xs + np.sin(a) * ys) + warp) / period)
    if rng.random() < 0.5:
        t = t ** rng.uniform(0.5, 2.0)
    return _colorize(t.astype(np.float32), random_color(rng), random_color(rng))


def _noise(rng, h, w):
    t = value_noise(rng, h, w, octaves=int(rng.integers(2, 6)))
    return _colorize(t, random_color(rng), random_color(rng))


def _shapes(rng, h, w):
    img = np.empty((h, w, 3), np.float32)
    img[:] = random_color(rng)
    scale = min(h, w)
    for _ in range(int(rng.integers(5, 40))):
        col = tuple(float(c) for c in random_color(rng))
        kind = rng.integers(4)
        thick = -1 if rng.random() < 0.7 else int(rng.integers(1, 6))
        c = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        r = int(rng.uniform(0.02, 0.3) * scale)
        if kind == 0:
            cv2.circle(img, c, max(r, 1), col, thick, cv2.LINE_AA)
        elif kind == 1:
            d = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            cv2.rectangle(img, c, (min(d[0], c[0] + 2 * r), min(d[1], c[1] + 2 * r)), col, thick, cv2.LINE_AA)
        elif kind == 2:
            d = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            cv2.line(img, c, d, col, int(rng.integers(1, 8)), cv2.LINE_AA)
        else:
            pts = (np.asarray(c) + rng.normal(0, r + 1, (int(rng.integers(3, 7)), 2))).astype(np.int32)
            cv2.fillPoly(img, [pts], col, cv2.LINE_AA)
    return img


def _flat(rng, h, w):
    img = np.empty((h, w, 3), np.float32)
    img[:] = random_color(rng)
    return img


_MAKERS = {"noise": _noise, "gradient": _gradient, "checker": _checker, "stripes": _stripes, "shapes": _shapes,
           "flat": _flat}


def random_texture(rng: np.random.Generator, h: int, w: int, kinds: tuple[str, ...] = TEXTURE_KINDS,
                   blend_p: float = 0.4) -> np.ndarray:
    """An (h, w, 3) float32 RGB texture in [0, 255] of a random kind, sometimes two kinds blended by noise.

    Parameters
    ----------
    kinds : tuple of str
        Subset of :data:`TEXTURE_KINDS` to draw from.
    blend_p : float
        Probability of blending a second texture through a smooth noise mask.
    """
    bad = [k for k in kinds if k not in _MAKERS]
    if bad or not kinds:
        raise ConfigError(f"texture kinds must be a non-empty subset of {TEXTURE_KINDS}, got {kinds}")
    img = _MAKERS[kinds[int(rng.integers(len(kinds)))]](rng, h, w)
    if rng.random() < blend_p:
        other = _MAKERS[kinds[int(rng.integers(len(kinds)))]](rng, h, w)
        m = value_noise(rng, h, w, octaves=2)[..., None]
        img = img * m + other * (1 - m)
    if rng.random() < 0.5:  # fine grain
        img = img + rng.normal(0, rng.uniform(2, 12), (h, w, 1)).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.float32)
