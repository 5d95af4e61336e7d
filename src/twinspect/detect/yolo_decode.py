"""Pure-numpy pre- and post-processing of YOLO detectors: letterbox, YOLOv8 output decoding, NMS, box IoU.

Boxes are ``(x0, y0, x1, y1)`` in continuous pixel coordinates where pixel ``i`` spans ``[i, i + 1)``: the
box of a mask is ``(min col, min row, max col + 1, max row + 1)``. In these coordinates a resize by ``s``
maps ``x`` to ``s * x`` exactly (OpenCV's half-pixel convention), so the letterbox inverse is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from twinspect.core.errors import DetectionError

__all__ = ["Letterbox", "letterbox", "decode_yolov8", "nms", "box_iou", "LETTERBOX_FILL"]

LETTERBOX_FILL = 114  # the grey ultralytics pads with (training and export)


@dataclass(frozen=True)
class Letterbox:
    """How an image was fitted into a ``size x size`` network input.

    Attributes
    ----------
    scale_x, scale_y : float
        Input pixels per original pixel along x / y (equal up to the rounding of the resized size).
    pad_x, pad_y : int
        Left / top padding in input pixels.
    width, height : int
        Original image size in pixels.
    """

    scale_x: float
    scale_y: float
    pad_x: int
    pad_y: int
    width: int
    height: int

    def to_original(self, boxes: np.ndarray) -> np.ndarray:
        """Map (n, 4) xyxy boxes from network-input to original pixel coordinates, clipped to the image."""
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4).copy()
        b[:, [0, 2]] = (b[:, [0, 2]] - self.pad_x) / self.scale_x
        b[:, [1, 3]] = (b[:, [1, 3]] - self.pad_y) / self.scale_y
        b[:, [0, 2]] = b[:, [0, 2]].clip(0, self.width)
        b[:, [1, 3]] = b[:, [1, 3]].clip(0, self.height)
        return b

    def to_input(self, boxes: np.ndarray) -> np.ndarray:
        """Map (n, 4) xyxy boxes from original to network-input pixel coordinates (the inverse of ``to_original``)."""
        b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4).copy()
        b[:, [0, 2]] = b[:, [0, 2]] * self.scale_x + self.pad_x
        b[:, [1, 3]] = b[:, [1, 3]] * self.scale_y + self.pad_y
        return b


def letterbox(image: np.ndarray, size: int, fill: int = LETTERBOX_FILL) -> tuple[np.ndarray, Letterbox]:
    """Resize ``image`` to fit ``size x size`` keeping its aspect ratio, and pad it centred with ``fill``.

    Parameters
    ----------
    image : (H, W, 3) uint8
    size : int
        Side of the square network input in pixels.

    Returns
    -------
    out : (size, size, 3) uint8
        Downscaling uses area interpolation (as the training images were written), upscaling bilinear.
    lb : Letterbox
        The mapping, for :meth:`Letterbox.to_original`.
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise DetectionError(f"letterbox needs an (H, W, 3) image, got shape {img.shape}")
    if int(size) != size or size < 1:
        raise DetectionError(f"letterbox size must be a positive integer, got {size!r}")
    h, w = img.shape[:2]
    r = min(size / h, size / w)
    nw, nh = min(max(round(w * r), 1), size), min(max(round(h * r), 1), size)
    if (nw, nh) != (w, h):
        interp = cv2.INTER_AREA if r < 1 else cv2.INTER_LINEAR
        img = cv2.resize(img, (nw, nh), interpolation=interp)
    px, py = (size - nw) // 2, (size - nh) // 2
    out = np.full((size, size, 3), fill, np.uint8)
    out[py:py + nh, px:px + nw] = img
    return out, Letterbox(nw / w, nh / h, px, py, w, h)


def decode_yolov8(
    output: np.ndarray, conf_threshold: float = 0.25, class_id: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidates of a YOLOv8/YOLO11 detection head (ultralytics ONNX export, NMS not included).

    Parameters
    ----------
    output : (1, 4 + nc, N) or (4 + nc, N) float
        Rows 0-3: box centre x, centre y, width, height in network-input pixels; rows 4..: class scores in [0, 1].
    conf_threshold : float
        Candidates whose best class score is below this are dropped.
    class_id : int, optional
        Score only this class (default: the best class of each candidate).

    Returns
    -------
    boxes : (n, 4) float64
        xyxy in network-input pixels.
    scores : (n,) float64
    classes : (n,) int64
    """
    out = np.asarray(output)
    if out.ndim == 3 and out.shape[0] == 1:
        out = out[0]
    if out.ndim != 2 or out.shape[0] < 5:
        raise DetectionError(
            f"YOLOv8 output must be (1, 4 + nc, N) with nc >= 1, got shape {np.shape(output)}"
        )
    nc = out.shape[0] - 4
    cls_scores = out[4:].astype(np.float64)
    if class_id is None:
        classes = cls_scores.argmax(0)
        scores = cls_scores[classes, np.arange(out.shape[1])]
    else:
        if not 0 <= class_id < nc:
            raise DetectionError(f"class_id must be in [0, {nc}), got {class_id}")
        classes = np.full(out.shape[1], class_id, np.int64)
        scores = cls_scores[class_id]
    keep = scores >= conf_threshold
    cx, cy, bw, bh = out[:4, keep].astype(np.float64)
    boxes = np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)
    return boxes, scores[keep], classes[keep].astype(np.int64)


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise intersection over union of (n, 4) and (m, 4) xyxy boxes -> (n, m) float64 (0 for empty boxes)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    iw = np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0])
    ih = np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1])
    inter = iw.clip(0) * ih.clip(0)
    area_a = (a[:, 2] - a[:, 0]).clip(0) * (a[:, 3] - a[:, 1]).clip(0)
    area_b = (b[:, 2] - b[:, 0]).clip(0) * (b[:, 3] - b[:, 1]).clip(0)
    union = area_a[:, None] + area_b[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float = 0.45, max_detections: int = 100,
        classes: np.ndarray | None = None) -> np.ndarray:
    """Greedy non-maximum suppression; indices of the kept boxes, best score first.

    A box is suppressed when its IoU with a kept, higher-scoring box (of the same class, if ``classes`` is
    given) exceeds ``iou_threshold``. Ties in score keep the earlier index.

    Parameters
    ----------
    boxes : (n, 4) float
        xyxy.
    scores : (n,) float
    max_detections : int
        At most this many indices are returned.
    classes : (n,) int, optional
        Per-class NMS when given.
    """
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if len(b) != len(s):
        raise DetectionError(f"nms: {len(b)} boxes but {len(s)} scores")
    if classes is not None:
        c = np.asarray(classes).reshape(-1)
        if len(c) != len(b):
            raise DetectionError(f"nms: {len(b)} boxes but {len(c)} classes")
        # offset every class far apart so boxes of different classes never overlap
        span = float(np.abs(b).max()) + 1.0 if len(b) else 1.0
        b = b + (c.astype(np.float64) * 2 * span)[:, None]
    order = np.argsort(-s, kind="stable")
    keep: list[int] = []
    while len(order) and len(keep) < max_detections:
        i = int(order[0])
        keep.append(i)
        if len(order) == 1:
            break
        ious = box_iou(b[i:i + 1], b[order[1:]])[0]
        order = order[1:][ious <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)
