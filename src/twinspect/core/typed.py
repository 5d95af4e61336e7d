"""Shape and unit aliases for the arrays that cross stage boundaries (in the spirit of trimesh's ``typed.py``).

They document what a signature expects; numpy's typing does not check shapes, so the docstrings still give them.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

__all__ = ["Box", "Shape2", "DepthMM", "RGBImage", "Mask", "PartMap", "PointsMM", "FloatArray", "IntArray"]

Box: TypeAlias = tuple[int, int, int, int]
"""Pixel rectangle ``(x0, y0, x1, y1)``, end exclusive."""

Shape2: TypeAlias = tuple[int, int]
"""Image shape ``(height, width)`` in pixels."""

DepthMM: TypeAlias = NDArray[np.float32]
"""(H, W) float32 camera-space Z in mm; 0 = invalid / background."""

RGBImage: TypeAlias = NDArray[np.uint8]
"""(H, W, 3) uint8 colour image, RGB order."""

Mask: TypeAlias = NDArray[np.bool_]
"""(H, W) bool pixel mask."""

PartMap: TypeAlias = NDArray[np.int16]
"""(H, W) int16 part index per pixel; -1 = background / not judged."""

PointsMM: TypeAlias = NDArray[np.floating]
"""(n, 3) float points in mm (camera or model frame, as the name says)."""

FloatArray: TypeAlias = NDArray[np.floating]
IntArray: TypeAlias = NDArray[np.integer]
