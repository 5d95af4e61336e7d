"""Detector benchmark on a BOP dataset: mAP50, box IoU with the projected ground truth, ONNX inference time.

Ground-truth box of an instance: the pixel box (end exclusive) of the nominal CAD model rendered alone at its
``scene_gt`` pose by the twin renderer, i.e. the projected GT pose, not the visible box (the motor of the
synthetic datasets is never occluded, so both agree except where a defect removed or moved a coil).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from twinspect.core.errors import ConfigError, DataFormatError

__all__ = ["average_precision", "match_detections", "bench_detect", "IOU_TARGET"]

log = logging.getLogger(__name__)

IOU_TARGET = 0.8


def average_precision(scores: np.ndarray, is_tp: np.ndarray, n_gt: int) -> float:
    """VOC average precision: area under the all-point interpolated precision-recall curve.

    Everingham et al., "The PASCAL Visual Object Classes (VOC) Challenge", IJCV 2010 (the VOC2010+ rule: the
    precision at recall r is the maximum precision at any recall >= r).

    Parameters
    ----------
    scores : (n,) float
        Confidence of every detection of every image.
    is_tp : (n,) bool
        Whether each detection matched a ground-truth box (see :func:`match_detections`).
    n_gt : int
        Number of ground-truth boxes.
    """
    s = np.asarray(scores, np.float64).reshape(-1)
    tp = np.asarray(is_tp, bool).reshape(-1)
    if len(s) != len(tp):
        raise ConfigError(f"scores and is_tp must have one entry per detection, got {len(s)} and {len(tp)}")
    if n_gt <= 0:
        return float("nan")
    if not len(s):
        return 0.0
    order = np.argsort(-s, kind="stable")
    ctp = np.cumsum(tp[order])
    cfp = np.cumsum(~tp[order])
    recall = ctp / n_gt
    precision = ctp / np.maximum(ctp + cfp, 1)
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    i = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))


def match_detections(boxes: np.ndarray, scores: np.ndarray, gt_boxes: np.ndarray,
                     iou_threshold: float = 0.5) -> np.ndarray:
    """Greedy VOC matching in one image: (n,) bool, true where a detection is a true positive.

    Detections are taken in decreasing score; each claims the unclaimed ground-truth box it overlaps most if
    that IoU is >= ``iou_threshold``; later detections of a claimed box are false positives.
    """
    from twinspect.detect.yolo_decode import box_iou

    b = np.asarray(boxes, np.float64).reshape(-1, 4)
    g = np.asarray(gt_boxes, np.float64).reshape(-1, 4)
    tp = np.zeros(len(b), bool)
    if not len(b) or not len(g):
        return tp
    ious = box_iou(b, g)
    claimed = np.zeros(len(g), bool)
    for i in np.argsort(-np.asarray(scores, np.float64), kind="stable"):
        cand = np.where(claimed, -1.0, ious[i])
        j = int(np.argmax(cand))
        if cand[j] >= iou_threshold:
            tp[i] = True
            claimed[j] = True
    return tp


def _frames(dataset: Path):
    """Yield ``(scene_dir, im_id, intrinsics, [poses of obj_id])`` for every image of a BOP dataset."""
    from twinspect.io.atomic import read_json
    from twinspect.io.bop import read_camera_json, read_scene_camera, read_scene_gt

    base, _ = read_camera_json(dataset / "camera.json")
    info_path = dataset / "dataset_info.json"
    obj_id = int(read_json(info_path).get("obj_id", 1)) if info_path.is_file() else None
    scenes = sorted(p for p in (dataset / "scenes").glob("[0-9]*") if (p / "scene_gt.json").is_file())
    if not scenes:
        raise DataFormatError(f"{dataset}: no scenes/NNNNNN/scene_gt.json found (expected a twinspect BOP dataset)")
    for sd in scenes:
        cams = read_scene_camera(sd / "scene_camera.json", base.width, base.height)
        for im_id, insts in read_scene_gt(sd / "scene_gt.json").items():
            if im_id not in cams:
                raise DataFormatError(f"{sd / 'scene_camera.json'}: no entry for image {im_id}")
            poses = [g.pose for g in insts if obj_id is None or g.obj_id == obj_id]
            yield sd, im_id, cams[im_id].intrinsics, poses


def _pixel_box(box, shape) -> tuple[int, int, int, int]:
    h, w = shape
    x0, y0, x1, y1 = (int(round(v)) for v in box)
    x0, y0 = min(max(x0, 0), w - 1), min(max(y0, 0), h - 1)
    return x0, y0, min(max(x1, x0 + 1), w), min(max(y1, y0 + 1), h)


def bench_detect(
    onnx_path: str | os.PathLike[str],
    dataset: str | os.PathLike[str],
    model_path: str | os.PathLike[str] | None = None,
    conf_threshold: float = 0.25,
    limit: int | None = None,
    warmup: int = 3,
    threads: int = 1,
    progress=None,
) -> dict:
    """Run an ONNX detector over every frame of a BOP dataset and score it against the projected GT boxes.

    Parameters
    ----------
    onnx_path : path
        ``detector.onnx`` (with its ``detector.json``).
    dataset : path
        A BOP dataset folder (``camera.json``, ``scenes/NNNNNN/{rgb,scene_gt.json,scene_camera.json}``).
    model_path : path, optional
        The CAD model for the GT boxes (default ``DATASET/models/assembly.json``).
    conf_threshold : float
        Operating threshold: the box IoU of a frame is that of its best detection with a score >= this (0 when
        there is none). mAP50 uses every detection down to a score of 0.001.
    limit : int, optional
        Only the first ``limit`` frames.
    warmup : int
        Untimed runs on the first frame.
    threads : int
        onnxruntime intra-op threads (see :class:`~twinspect.detect.onnx.OnnxDetectorConfig`).

    Returns
    -------
    dict
        ``map50``, ``iou`` (mean, median, ``frac_ge_0.8``), ``ms`` (onnxruntime call alone, and with letterbox,
        decoding and NMS: median, p90), counts and the worst frames.
    """
    from twinspect.cad.loaders import load_assembly
    from twinspect.detect.onnx import OnnxDetector, OnnxDetectorConfig

    dataset = Path(dataset)
    if not (dataset / "camera.json").is_file():
        raise DataFormatError(f"{dataset}: not a BOP dataset (camera.json not found)")
    model_path = Path(model_path) if model_path is not None else dataset / "models" / "assembly.json"
    model = load_assembly(model_path)
    cfg = OnnxDetectorConfig(conf_threshold=0.001, max_detections=100, threads=threads)
    det = OnnxDetector(onnx_path, model, cfg)
    frames = list(_frames(dataset))
    if limit is not None:
        frames = frames[:limit]
    if not frames:
        raise DataFormatError(f"{dataset}: no frames")
    all_scores, all_tp, ious, inf_ms, tot_ms, rows, n_gt = _score_frames(det, model, frames, warmup, conf_threshold,
                                                                        progress)
    return _detect_report(onnx_path, dataset, det.imgsz, threads, len(frames), n_gt, all_scores, all_tp, ious,
                          inf_ms, tot_ms, rows, conf_threshold)

def _detect_report(onnx_path, dataset: Path, imgsz: int, threads: int, n_frames: int, n_gt: int,
                   all_scores: list, all_tp: list, ious: list, inf_ms: list, tot_ms: list, rows: list,
                   conf_threshold: float) -> dict:
    """The JSON report of :func:`bench_detect` from its per-frame measurements."""
    scores = np.concatenate(all_scores) if all_scores else np.zeros(0)
    tp = np.concatenate(all_tp) if all_tp else np.zeros(0, bool)
    iou_arr = np.asarray(ious, np.float64)
    at_conf = scores >= conf_threshold
    ms = np.asarray(inf_ms)
    tot = np.asarray(tot_ms)
    return {
        "detector": str(Path(onnx_path)),
        "dataset": str(dataset),
        "gt_box": "bbox of the nominal CAD model rendered at the scene_gt pose (projected GT pose)",
        "imgsz": imgsz,
        "threads": threads,
        "n_frames": n_frames,
        "n_gt": n_gt,
        "map50": round(average_precision(scores, tp, n_gt), 4),
        "conf_threshold": conf_threshold,
        "recall_at_conf": round(float(tp[at_conf].sum()) / max(n_gt, 1), 4),
        "false_positives_at_conf": int((~tp[at_conf]).sum()),
        "iou": {
            "mean": round(float(iou_arr.mean()), 4) if len(iou_arr) else None,
            "median": round(float(np.median(iou_arr)), 4) if len(iou_arr) else None,
            f"frac_ge_{IOU_TARGET}": round(float((iou_arr >= IOU_TARGET).mean()), 4) if len(iou_arr) else None,
            "frac_ge_0.5": round(float((iou_arr >= 0.5).mean()), 4) if len(iou_arr) else None,
        },
        "ms": {
            "inference_median": round(float(np.median(ms)), 2),
            "inference_p90": round(float(np.percentile(ms, 90)), 2),
            "total_median": round(float(np.median(tot)), 2),
            "total_p90": round(float(np.percentile(tot, 90)), 2),
        },
        "worst_frames": sorted(rows, key=lambda r: r["iou"])[:5],
    }



def _score_frames(det, model, frames: list, warmup: int, conf_threshold: float, progress):
    """Run the detector on every frame; scores, true-positive flags, box IoUs, timings and per-frame rows."""
    from twinspect.detect.yolo_decode import box_iou
    from twinspect.io.bop import image_path
    from twinspect.io.images import read_rgb
    from twinspect.render import create_renderer
    from twinspect.train.randomize import mask_box

    all_scores, all_tp, ious, inf_ms, tot_ms, rows = [], [], [], [], [], []
    n_gt = 0
    with create_renderer(model) as renderer:
        for k, (sd, im_id, intr, poses) in enumerate(frames):
            rgb = read_rgb(image_path(sd, "rgb", im_id), intr)
            gts = [b for b in (mask_box(renderer.render(p, intr).mask) for p in poses) if b is not None]
            if k == 0:
                for _ in range(warmup):
                    det.predict(rgb)
            pred = det.predict(rgb)
            inf_ms.append(pred.inference_ms)
            tot_ms.append(pred.preprocess_ms + pred.inference_ms + pred.postprocess_ms)
            g = np.asarray(gts, np.float64).reshape(-1, 4)
            n_gt += len(g)
            all_scores.append(pred.scores)
            all_tp.append(match_detections(pred.boxes_xyxy, pred.scores, g, 0.5))
            if len(g):
                ok = pred.scores >= conf_threshold
                iou, score = 0.0, 0.0
                if ok.any():
                    top = _pixel_box(pred.boxes_xyxy[int(np.flatnonzero(ok)[0])], rgb.shape[:2])
                    iou, score = float(box_iou(np.asarray([top]), g).max()), float(pred.scores[ok][0])
                ious.append(iou)
                rows.append({"scene": sd.name, "im_id": im_id, "iou": round(iou, 4), "score": round(score, 4)})
            if progress:
                progress("frames", k + 1, len(frames))
    return all_scores, all_tp, ious, inf_ms, tot_ms, rows, n_gt
