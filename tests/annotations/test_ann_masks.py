"""Mask, RLE and polygon conversions against pycocotools."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils

from twinspect.annotations import (
    area_of_mask,
    bbox_of_mask,
    mask_to_polygons,
    mask_to_rle,
    polygons_to_mask,
    rle_to_mask,
    segmentation_to_mask,
)
from twinspect.core.errors import AnnotationError

# pycocotools decode with numpy 2 warns about __array__(copy=...); not ours to fix
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")

H, W = 48, 64


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_rle_round_trip_matches_pycocotools():
    rng = np.random.default_rng(7)
    for _ in range(20):
        mask = rng.random((H, W)) < 0.3
        rle = mask_to_rle(mask)
        assert rle["size"] == [H, W] and isinstance(rle["counts"], str)
        back = rle_to_mask(rle)
        assert back.dtype == bool and back.shape == (H, W)
        np.testing.assert_array_equal(back, mask)
        coco = mask_utils.decode({"size": rle["size"], "counts": rle["counts"].encode()})
        np.testing.assert_array_equal(back, coco.astype(bool))
        encoded = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
        assert bbox_of_mask(mask) == mask_utils.toBbox(encoded).tolist()
        assert area_of_mask(mask) == int(mask.sum())


def test_rle_uncompressed_and_edge_masks():
    full = np.ones((H, W), bool)
    np.testing.assert_array_equal(rle_to_mask(mask_to_rle(full)), full)
    empty = np.zeros((H, W), bool)
    np.testing.assert_array_equal(rle_to_mask(mask_to_rle(empty)), empty)
    assert bbox_of_mask(empty) == [0.0, 0.0, 0.0, 0.0]
    np.testing.assert_array_equal(rle_to_mask({"size": [2, 2], "counts": [1, 2, 1]}), [[False, True], [True, False]])


@pytest.mark.parametrize(
    "counts",
    ["", "!!", "0", "P"],  # empty, bad characters, too few pixels, truncated value
)
def test_bad_rle_raises(counts):
    with pytest.raises(AnnotationError, match="RLE counts"):
        rle_to_mask({"size": [H, W], "counts": counts})


def test_rectangle_polygon_is_exact():
    mask = np.zeros((H, W), bool)
    mask[10:20, 5:25] = True
    polys = mask_to_polygons(mask)
    assert polys == [[5.0, 10.0, 5.0, 20.0, 25.0, 20.0, 25.0, 10.0]]
    back = polygons_to_mask(polys, H, W)
    assert _iou(back, mask) > 0.95
    np.testing.assert_array_equal(back, mask)


def _shapes():
    disk = np.zeros((H, W), np.uint8)
    cv2.circle(disk, (30, 24), 10, 1, -1)
    tri = np.zeros((H, W), np.uint8)
    cv2.fillPoly(tri, [np.array([[5, 40], [40, 5], [60, 45]])], 1)
    ell = np.zeros((H, W), bool)
    ell[5:30, 5:10] = True
    ell[25:30, 5:30] = True
    line = np.zeros((H, W), bool)
    line[10, 5:40] = True
    return {"disk": disk.astype(bool), "triangle": tri.astype(bool), "L": ell, "line": line}


@pytest.mark.parametrize("name", ["disk", "triangle", "L", "line"])
def test_polygons_outline_shapes(name):
    mask = _shapes()[name]
    polys = mask_to_polygons(mask)
    assert len(polys) == 1
    assert all(len(p) >= 6 and len(p) % 2 == 0 for p in polys)
    assert _iou(polygons_to_mask(polys, H, W), mask) > 0.95


def test_polygons_one_per_region_and_min_area():
    mask = np.zeros((H, W), bool)
    mask[5:15, 5:15] = True
    mask[30:40, 40:60] = True
    mask[2, 60] = True
    assert len(mask_to_polygons(mask)) == 3
    polys = mask_to_polygons(mask, min_area_px=2.0)
    assert len(polys) == 2
    np.testing.assert_array_equal(polygons_to_mask(polys, H, W), mask & ~(np.arange(W) == 60)[None, :])
    assert mask_to_polygons(np.zeros((H, W), bool)) == []


def test_segmentation_to_mask_dispatches_and_checks_size():
    mask = np.zeros((H, W), bool)
    mask[3:9, 4:12] = True
    np.testing.assert_array_equal(segmentation_to_mask(mask_to_rle(mask), H, W), mask)
    np.testing.assert_array_equal(segmentation_to_mask(mask_to_polygons(mask), H, W), mask)
    with pytest.raises(AnnotationError, match="RLE size"):
        segmentation_to_mask(mask_to_rle(mask), H + 1, W)


def test_bad_inputs():
    with pytest.raises(AnnotationError, match="at least 6"):
        polygons_to_mask([[1.0, 1.0, 10.0, 10.0]], H, W)
    with pytest.raises(AnnotationError, match="dtype"):
        mask_to_rle(np.zeros((H, W), np.float32))
    with pytest.raises(AnnotationError, match="shape"):
        mask_to_polygons(np.zeros((H, W, 3), bool))
    np.testing.assert_array_equal(rle_to_mask(mask_to_rle(np.eye(4, dtype=np.uint8) * 255)), np.eye(4, dtype=bool))
