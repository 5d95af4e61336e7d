"""Conversions between boolean masks, COCO RLE and COCO polygons (pure functions).

Conventions are those of pycocotools: RLE runs are column-major and start with background; pixel
``(u, v)`` covers the square ``[u, u + 1] x [v, v + 1]`` of polygon coordinates, so a polygon drawn on
pixel corners rasterises back to exactly the pixels it encloses.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from twinspect.annotations.schema import RleSegmentation
from twinspect.core.errors import AnnotationError

__all__ = [
    "mask_to_rle",
    "rle_to_mask",
    "rle_counts",
    "mask_to_polygons",
    "polygons_to_mask",
    "segmentation_to_mask",
    "bbox_of_mask",
    "area_of_mask",
]

_MAX_CHUNKS = 13  # 13 chunks of 5 bits hold any 64-bit run length


def _as_mask(mask: Any, name: str = "mask") -> np.ndarray:
    """Check a 2-D mask (bool, or integers where non-zero is foreground) and return it as bool."""
    arr = np.asarray(mask)
    if arr.ndim != 2:
        raise AnnotationError(f"{name}: expected a 2-D (H, W) array, got shape {arr.shape}")
    if arr.dtype == bool:
        return arr
    if np.issubdtype(arr.dtype, np.integer):
        return arr != 0
    raise AnnotationError(f"{name}: expected a bool (or integer) array, got dtype {arr.dtype}")


def _check_size(height: int, width: int) -> tuple[int, int]:
    if int(height) != height or int(width) != width or height < 1 or width < 1:
        raise AnnotationError(f"mask size: expected integers height, width >= 1, got {height}x{width}")
    return int(height), int(width)


def mask_to_rle(mask: np.ndarray) -> dict[str, Any]:
    """Encode a mask as compressed COCO RLE.

    Parameters
    ----------
    mask : (H, W) bool
        Foreground mask (an integer array is accepted, non-zero meaning foreground).

    Returns
    -------
    dict
        ``{"size": [H, W], "counts": str}``, as pycocotools ``mask.encode`` gives, counts decoded to str.
    """
    arr = _as_mask(mask)
    rle = mask_utils.encode(np.asfortranarray(arr.astype(np.uint8)))
    return {"size": [int(arr.shape[0]), int(arr.shape[1])], "counts": rle["counts"].decode("ascii")}


def rle_counts(counts: str) -> list[int]:
    """Decompress the counts string of a COCO RLE into run lengths (pycocotools ``rleFrString``).

    Parameters
    ----------
    counts : str
        Compressed counts (characters ``'0'`` to ``'o'``).

    Returns
    -------
    list of int
        Run lengths, alternating background and foreground, starting with background.

    Raises
    ------
    AnnotationError
        On a character outside the alphabet, a truncated value or a negative run length.
    """
    runs: list[int] = []
    pos, n = 0, len(counts)
    while pos < n:
        value, chunk, more = 0, 0, True
        while more:
            if pos >= n:
                raise AnnotationError(f"RLE counts: expected a complete run length, got a truncated string at {pos}")
            if chunk >= _MAX_CHUNKS:
                raise AnnotationError(f"RLE counts: expected run lengths below 2^64, got a longer value at {pos}")
            code = ord(counts[pos]) - 48
            if not 0 <= code < 64:
                raise AnnotationError(
                    f"RLE counts: expected characters '0'..'o', got {counts[pos]!r} at position {pos}"
                )
            value |= (code & 0x1F) << (5 * chunk)
            more = bool(code & 0x20)
            pos += 1
            chunk += 1
            if not more and code & 0x10:
                value |= -1 << (5 * chunk)
        if len(runs) > 2:
            value += runs[-2]
        if value < 0:
            raise AnnotationError(f"RLE counts: expected run lengths >= 0, got {value} as run {len(runs)}")
        runs.append(value)
    return runs


def _rle_parts(rle: Mapping[str, Any] | RleSegmentation) -> tuple[int, int, Any]:
    if isinstance(rle, RleSegmentation):
        size, counts = rle.size, rle.counts
    elif isinstance(rle, Mapping) and "size" in rle and "counts" in rle:
        size, counts = rle["size"], rle["counts"]
    else:
        raise AnnotationError(f"RLE: expected a mapping with 'size' and 'counts', got {rle!r:.80}")
    if not isinstance(size, Sequence) or len(size) != 2:
        raise AnnotationError(f"RLE size: expected [height, width], got {size!r}")
    height, width = _check_size(*size)
    return height, width, counts


def rle_to_mask(rle: Mapping[str, Any] | RleSegmentation) -> np.ndarray:
    """Decode a COCO RLE (compressed str/bytes counts, or uncompressed list counts) to a mask.

    The run lengths are checked to add up to ``H * W`` before decoding (pycocotools does not check).

    Parameters
    ----------
    rle : dict or RleSegmentation
        ``{"size": [H, W], "counts": ...}``.

    Returns
    -------
    (H, W) bool
        The mask.

    Raises
    ------
    AnnotationError
        When the counts do not decode or do not cover exactly ``H * W`` pixels.
    """
    height, width, counts = _rle_parts(rle)
    if isinstance(counts, bytes):
        counts = counts.decode("ascii", errors="replace")
    if isinstance(counts, str):
        runs = rle_counts(counts)
    elif isinstance(counts, Sequence) and all(isinstance(c, int) and c >= 0 for c in counts):
        runs = list(counts)
    else:
        raise AnnotationError(f"RLE counts: expected a str or a list of ints >= 0, got {counts!r:.80}")
    total = sum(runs)
    if total != height * width:
        raise AnnotationError(
            f"RLE counts: expected run lengths adding up to {height}x{width} = {height * width} pixels, "
            f"got {total}"
        )
    values = np.arange(len(runs)) % 2 == 1
    flat = np.repeat(values, runs)
    return np.ascontiguousarray(flat.reshape(width, height).T)


def _offset_polygon(points: np.ndarray, distance: float) -> np.ndarray:
    """Move every edge of a closed polygon ``distance`` outwards (mitred corners, mitre <= 2 distance)."""
    prev_edge = points - np.roll(points, 1, axis=0)
    next_edge = np.roll(points, -1, axis=0) - points
    signed_area = 0.5 * np.sum(points[:, 0] * np.roll(points[:, 1], -1) - np.roll(points[:, 0], -1) * points[:, 1])
    sign = 1.0 if signed_area >= 0 else -1.0

    def normals(edges: np.ndarray) -> np.ndarray:
        length = np.linalg.norm(edges, axis=1, keepdims=True)
        unit = edges / np.maximum(length, 1e-12)
        return sign * np.stack([unit[:, 1], -unit[:, 0]], axis=1)

    n_prev, n_next = normals(prev_edge), normals(next_edge)
    cos = np.sum(n_prev * n_next, axis=1, keepdims=True)
    miter = (n_prev + n_next) / np.maximum(1.0 + cos, 1e-12)
    length = np.linalg.norm(miter, axis=1, keepdims=True)
    miter = np.where(length > 2.0, miter * (2.0 / np.maximum(length, 1e-12)), miter)
    return points + distance * miter


def mask_to_polygons(
    mask: np.ndarray, min_area_px: float = 1.0, epsilon_px: float = 0.5
) -> list[list[float]]:
    """Outline each connected region of a mask with a COCO polygon.

    Outer contours only (holes are filled: COCO polygons cannot describe them). Contours are traced
    on the mask upsampled 2x and moved half a sub-pixel outwards, so that they run along pixel
    borders rather than through pixel centres, then simplified with ``cv2.approxPolyDP``.

    Parameters
    ----------
    mask : (H, W) bool
        Foreground mask.
    min_area_px : float
        Polygons enclosing fewer pixels than this are dropped.
    epsilon_px : float
        Maximum distance in pixels between the contour and its simplified polygon.

    Returns
    -------
    list of list of float
        One flat ``[x1, y1, x2, y2, ...]`` per region, each with at least 3 points, coordinates in
        pixels within ``[0, W] x [0, H]``; empty when the mask is empty.
    """
    arr = _as_mask(mask)
    if min_area_px < 0 or epsilon_px < 0:
        raise AnnotationError(
            f"mask_to_polygons: expected min_area_px, epsilon_px >= 0, got {min_area_px}, {epsilon_px}"
        )
    height, width = arr.shape
    up = np.repeat(np.repeat(arr.astype(np.uint8), 2, axis=0), 2, axis=1)
    contours, _ = cv2.findContours(up, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    polygons: list[tuple[float, float, list[float]]] = []
    for contour in contours:
        for eps in (2.0 * epsilon_px, 0.5 * epsilon_px, 0.0):  # thin regions collapse at large eps
            simple = cv2.approxPolyDP(contour, eps, True).reshape(-1, 2).astype(np.float64)
            if len(simple) >= 3:
                break
        else:
            continue
        points = (_offset_polygon(simple, 0.5) + 0.5) / 2.0
        points[:, 0] = np.clip(points[:, 0], 0.0, width)
        points[:, 1] = np.clip(points[:, 1], 0.0, height)
        coords = [round(float(v), 3) for v in points.reshape(-1)]
        area = area_of_mask(polygons_to_mask([coords], height, width))
        if area == 0 or area < min_area_px:
            continue
        polygons.append((float(points[:, 1].min()), float(points[:, 0].min()), coords))
    polygons.sort(key=lambda item: (item[0], item[1]))
    return [coords for _, _, coords in polygons]


def _check_polygons(polygons: Any) -> list[list[float]]:
    if not isinstance(polygons, Sequence) or isinstance(polygons, str | bytes) or not polygons:
        raise AnnotationError(f"polygons: expected a non-empty list of polygons, got {polygons!r:.80}")
    out = []
    for index, poly in enumerate(polygons):
        coords = np.asarray(poly, dtype=np.float64).reshape(-1)
        if coords.size % 2 != 0 or coords.size < 6:
            raise AnnotationError(
                f"polygon {index}: expected an even number of coordinates, at least 6 (3 points), got {coords.size}"
            )
        if not np.all(np.isfinite(coords)):
            raise AnnotationError(f"polygon {index}: expected finite coordinates, got {coords.tolist()!r:.80}")
        out.append(coords.tolist())
    return out


def polygons_to_mask(polygons: Sequence[Sequence[float]], height: int, width: int) -> np.ndarray:
    """Rasterise COCO polygons (their union) with pycocotools.

    Parameters
    ----------
    polygons : list of list of float
        Flat ``[x1, y1, x2, y2, ...]`` polygons in pixels, each with at least 3 points.
    height, width : int
        Size of the mask in pixels.

    Returns
    -------
    (height, width) bool
        Pixels inside any polygon.
    """
    height, width = _check_size(height, width)
    polys = _check_polygons(polygons)
    rle = mask_utils.merge(mask_utils.frPyObjects(polys, height, width))
    return rle_to_mask({"size": [height, width], "counts": rle["counts"]})


def segmentation_to_mask(segmentation: Any, height: int, width: int) -> np.ndarray:
    """Rasterise a segmentation (RLE dict / :class:`RleSegmentation`, or list of polygons).

    Parameters
    ----------
    segmentation : dict, RleSegmentation or list of list of float
        COCO segmentation.
    height, width : int
        Size of the image in pixels; an RLE must have this size.

    Returns
    -------
    (height, width) bool
        The mask.
    """
    height, width = _check_size(height, width)
    if isinstance(segmentation, RleSegmentation | Mapping):
        rle_h, rle_w, _ = _rle_parts(segmentation)
        if (rle_h, rle_w) != (height, width):
            raise AnnotationError(
                f"RLE size: expected the image size [{height}, {width}], got [{rle_h}, {rle_w}]"
            )
        return rle_to_mask(segmentation)
    return polygons_to_mask(segmentation, height, width)


def bbox_of_mask(mask: np.ndarray) -> list[float]:
    """Tight box of a mask, COCO ``[x, y, w, h]`` in pixels (``[0, 0, 0, 0]`` when empty).

    Parameters
    ----------
    mask : (H, W) bool

    Returns
    -------
    list of 4 float
        Same as pycocotools ``toBbox`` of the mask's RLE.
    """
    arr = _as_mask(mask)
    rows = np.flatnonzero(arr.any(axis=1))
    if rows.size == 0:
        return [0.0, 0.0, 0.0, 0.0]
    cols = np.flatnonzero(arr.any(axis=0))
    x0, y0 = int(cols[0]), int(rows[0])
    return [float(x0), float(y0), float(cols[-1] - x0 + 1), float(rows[-1] - y0 + 1)]


def area_of_mask(mask: np.ndarray) -> int:
    """Number of foreground pixels of a mask (``(H, W) bool``)."""
    return int(np.count_nonzero(_as_mask(mask)))
