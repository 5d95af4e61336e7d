"""Detection and the initial pose from scratch on a BOP scene of several objects (real clutter such as LM-O),
scored per object against ``scene_gt.json`` and ``scene_gt_info.json``.

A scene folder ``DATASET/test/NNNNNN`` (or any folder with ``rgb/``, ``depth/``, ``scene_camera.json``,
``scene_gt.json``, ``scene_gt_info.json``) with the dataset's ``camera.json`` and ``models/obj_NNNNNN.ply``
two levels up (BOP layout). BOP models are in millimetres (the format's convention) and so are their poses.
The ground-truth box of an object is BOP's ``bbox_visib`` (the box of its visible pixels).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twinspect.core.errors import DataFormatError
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose

__all__ = ["SceneObject", "SceneImage", "read_bop_scene", "bench_detect_scene", "bench_initial_scene",
           "FOUND_IOU", "FALSE_BOX_COVER"]

FOUND_IOU = 0.7
"""An object is found when its best box overlaps its ``bbox_visib`` by at least this IoU."""
FALSE_BOX_COVER = 0.5
"""A box is "on the board where no object is" when less than this share of it lies in any object's visible box."""


@dataclass(frozen=True)
class SceneObject:
    """One ground-truth object of a scene image.

    Attributes
    ----------
    obj_id : int
    model_path : Path
        Its ``obj_NNNNNN.ply`` (mm).
    pose : Pose
        Ground-truth model-to-camera pose (mm).
    box : tuple of 4 int
        BOP ``bbox_visib`` as ``(x0, y0, x1, y1)``, end exclusive.
    visible : float
        BOP ``visib_fract``.
    diameter_mm : float
    symmetric : bool
        ``models_info.json`` lists symmetries (ADD-S is then the pose error).
    """

    obj_id: int
    model_path: Path
    pose: Pose
    box: tuple[int, int, int, int]
    visible: float
    diameter_mm: float
    symmetric: bool


@dataclass(frozen=True, eq=False)
class SceneImage:
    """A frame of the scene with its objects."""

    im_id: int
    frame: RGBDFrame
    objects: tuple[SceneObject, ...]


def read_bop_scene(scene: str | os.PathLike[str], models_dir: str | os.PathLike[str] | None = None,
                   camera_json: str | os.PathLike[str] | None = None, images: list[int] | None = None,
                   min_visible: float = 0.0) -> list[SceneImage]:
    """The images of a BOP scene folder with their objects over ``min_visible`` (visible fraction).

    Raises
    ------
    DataFormatError
        When a file of the BOP layout is missing or the annotations disagree.
    """
    from twinspect.io.atomic import read_json
    from twinspect.io.bop import load_bop_frame, read_models_info

    sd = Path(scene)
    root = sd.parent.parent
    models = Path(models_dir) if models_dir is not None else root / "models"
    camera = Path(camera_json) if camera_json is not None else root / "camera.json"
    for need, what in ((sd / "scene_gt.json", "scene_gt.json"), (sd / "scene_gt_info.json", "scene_gt_info.json"),
                       (camera, "the dataset's camera.json"), (models / "models_info.json", "models_info.json")):
        if not need.is_file():
            raise DataFormatError(f"{sd}: {what} not found at {need} (expected a BOP scene: DATASET/test/NNNNNN with "
                                  f"DATASET/camera.json and DATASET/models/)")
    info_all = read_json(sd / "scene_gt_info.json")
    models_info = read_models_info(models / "models_info.json")
    gt_ids = sorted(int(k) for k in read_json(sd / "scene_gt.json"))
    out = []
    for im_id in gt_ids if images is None else images:
        frame, gts, _ = load_bop_frame(sd, im_id, camera)
        infos = info_all.get(str(im_id))
        if infos is None or len(infos) != len(gts):
            raise DataFormatError(f"{sd / 'scene_gt_info.json'}: image {im_id} needs one entry per scene_gt "
                                  f"instance ({len(gts)}), got {0 if infos is None else len(infos)}")
        objs = []
        for g, inf in zip(gts, infos, strict=True):
            path = models / f"obj_{g.obj_id:06d}.ply"
            if not path.is_file() or float(inf.get("visib_fract", 0.0)) < min_visible:
                continue
            x, y, w, h = (int(v) for v in inf["bbox_visib"])
            mi = models_info.get(g.obj_id, {})
            sym = bool(mi.get("symmetries_discrete") or mi.get("symmetries_continuous"))
            objs.append(SceneObject(g.obj_id, path, g.pose, (x, y, x + w, y + h), float(inf["visib_fract"]),
                                    float(mi.get("diameter", 0.0)), sym))
        out.append(SceneImage(im_id, frame, tuple(objs)))
    if not out:
        raise DataFormatError(f"{sd}: no images")
    return out


def _iou(a, b) -> float:
    from twinspect.detect.yolo_decode import box_iou

    return float(box_iou(np.asarray([a], np.float64), np.asarray([b], np.float64))[0, 0])


def _cover(box, others) -> float:
    """The largest share of ``box``'s area inside any one of ``others``."""
    x0, y0, x1, y1 = box
    area = max((x1 - x0) * (y1 - y0), 1)
    best = 0.0
    for a0, b0, a1, b1 in others:
        ix, iy = max(0, min(x1, a1) - max(x0, a0)), max(0, min(y1, b1) - max(y0, b0))
        best = max(best, ix * iy / area)
    return best


def _load(obj: SceneObject):
    from twinspect.cad.loaders import load_mesh

    return load_mesh(obj.model_path, unit="mm")  # BOP models are in mm


def _summary(rows: list[dict], key: str) -> dict:
    found = [r for r in rows if r[key]]
    ious = [r["iou"] for r in rows]
    return {"objects": len(rows), "found": len(found), "found_ids": [r["obj_id"] for r in found],
            "mean_iou": round(float(np.mean(ious)), 4) if ious else None}


def bench_detect_scene(scene: str | os.PathLike[str], detector: str = "clutter", min_visible: float = 0.9,
                       conf_threshold: float = 0.25, models_dir: str | os.PathLike[str] | None = None,
                       images: list[int] | None = None, progress=None) -> dict:
    """Each object's best box from ``detector`` against its ``bbox_visib``, and the boxes on empty board.

    Parameters
    ----------
    detector : str
        ``clutter``, ``plane`` or ``auto`` (training-free, run per object model as the inspection pipeline runs
        it, see :meth:`~twinspect.inspect.Inspector.detect`) or ``onnx:PATH`` (one run per image; its class
        names are the models' file stems, ``obj_NNNNNN``, as ``train-detector`` names them).
    min_visible : float
        Objects less visible than this are not scored (they stay as obstacles, and a box on one is no false box).
    conf_threshold : float
        Score threshold of the ONNX detector's boxes.

    Returns
    -------
    dict
        Per object: IoU, score, found (IoU >= :data:`FOUND_IOU`), seconds; a summary; for an ONNX detector the
        boxes at ``conf_threshold`` lying on no object (:data:`FALSE_BOX_COVER`).
    """
    from twinspect.detect.onnx import OnnxDetector, OnnxDetectorConfig
    from twinspect.inspect import InspectConfig, Inspector

    imgs = read_bop_scene(scene, models_dir, images=images)  # all objects: where a box may lie
    rows: list[dict] = []
    false_boxes: list[dict] = []
    onnx = None
    if detector.startswith("onnx:"):
        onnx = OnnxDetector(detector[5:], None, OnnxDetectorConfig(conf_threshold=conf_threshold, max_detections=100))
    scored = [[o for o in img.objects if o.visible >= min_visible] for img in imgs]
    total = sum(map(len, scored))
    for img, objects in zip(imgs, scored, strict=True):
        boxes_all = [o.box for o in img.objects]
        if onnx is not None:
            t0 = time.perf_counter()
            dets = onnx.detect_image(img.frame.rgb)
            seconds = time.perf_counter() - t0
            for d in dets:
                if _cover(d.bbox_xyxy, boxes_all) < FALSE_BOX_COVER:
                    false_boxes.append({"im_id": img.im_id, "label": d.label, "box": list(d.bbox_xyxy),
                                        "score": round(d.score, 4)})
        for obj in objects:
            model = _load(obj)
            if onnx is not None:
                mine = [d for d in dets if d.label == model.name]
                s = seconds
            else:
                with Inspector(model, InspectConfig(detector=detector)) as ins:
                    t0 = time.perf_counter()
                    mine = ins.detect(img.frame)
                    s = time.perf_counter() - t0
            best = mine[0] if mine else None
            iou = _iou(best.bbox_xyxy, obj.box) if best is not None else 0.0
            rows.append({"im_id": img.im_id, "obj_id": obj.obj_id, "visible": round(obj.visible, 3),
                         "iou": round(iou, 4), "score": round(best.score, 4) if best else None,
                         "box": list(best.bbox_xyxy) if best else None, "gt_box": list(obj.box),
                         "found": iou >= FOUND_IOU, "seconds": round(s, 3)})
            if progress:
                progress("objects", len(rows), total)
    summary = _summary(rows, "found")
    report: dict = {"benchmark": "detect_scene", "scene": str(Path(scene)), "detector": detector,
                    "gt_box": "BOP bbox_visib", "min_visible": min_visible, "found_iou": FOUND_IOU,
                    "summary": summary, "objects": rows}
    if onnx is not None:
        report["conf_threshold"] = conf_threshold
        report["false_boxes"] = false_boxes
        summary["false_boxes"] = len(false_boxes)
    return report


class _BoxDetector:
    """A fixed box as a trained detector reports it (no pose): the ``oracle`` detector."""

    name = "oracle"

    def __init__(self, box: tuple[int, int, int, int], label: str) -> None:
        self.box, self.label = box, label

    def detect(self, frame: RGBDFrame) -> list:
        from twinspect.core.geometry import box_mask
        from twinspect.detect.base import Detection

        return [Detection(self.box, 1.0, box_mask(self.box, frame.depth_mm.shape), self.label)]


def bench_initial_scene(scene: str | os.PathLike[str], detector: str = "auto", min_visible: float = 0.9,
                        models_dir: str | os.PathLike[str] | None = None, images: list[int] | None = None,
                        verdicts: bool = True, progress=None) -> dict:
    """The whole first frame from scratch per object (detect, initial pose, refine, judge) with
    :class:`~twinspect.inspect.Inspector` and the CLI's defaults; ADD (ADD-S for a symmetric object) against the
    ground truth, success within 10 % of the diameter, seconds, and with ``verdicts`` whether the verdicts
    equal those of the ground-truth pose.

    ``detector="oracle"`` gives each object its ``bbox_visib`` as a trained detector's box (BOP's "pose with
    ground-truth detections"): the initial pose alone, apart from detection."""
    from twinspect.evaluate.pose_metrics import add, adds
    from twinspect.inspect import InspectConfig, Inspector

    imgs = read_bop_scene(scene, models_dir, images=images, min_visible=min_visible)
    rows: list[dict] = []
    total = sum(len(i.objects) for i in imgs)
    for img in imgs:
        for obj in img.objects:
            model = _load(obj)
            pts = model.sample_surface(2000, 0)[0]
            given = _BoxDetector(obj.box, model.name) if detector == "oracle" else None
            with Inspector(model, InspectConfig(detector="auto" if given else detector), detector=given) as ins:
                t0 = time.perf_counter()
                res = ins.inspect(img.frame)
                seconds = time.perf_counter() - t0
                same = None
                if verdicts:
                    ref = ins.inspect(img.frame, initial_pose=obj.pose, pose_source="ground truth")
                    same = [v.verdict for v in res.verdicts] == [v.verdict for v in ref.verdicts]
            err = None
            if res.pose is not None:
                err = (adds if obj.symmetric else add)(res.pose, obj.pose, pts)
            ok = err is not None and err < 0.1 * obj.diameter_mm
            box = res.detection.bbox_xyxy if res.detection is not None else None
            rows.append({"im_id": img.im_id, "obj_id": obj.obj_id, "visible": round(obj.visible, 3),
                         "metric": "ADD-S" if obj.symmetric else "ADD",
                         "error_mm": None if err is None else round(float(err), 2),
                         "limit_mm": round(0.1 * obj.diameter_mm, 2), "posed": ok,
                         "iou": round(_iou(box, obj.box), 4) if box is not None else 0.0,
                         "verdicts": [v.verdict for v in res.verdicts], "same_verdicts_as_gt_pose": same,
                         "pose_status": res.pose_status, "reason": res.reason, "seconds": round(seconds, 3)})
            if progress:
                progress("objects", len(rows), total)
    s = _summary(rows, "posed")
    secs = [r["seconds"] for r in rows]
    s.update({"posed": s.pop("found"), "posed_ids": s.pop("found_ids"),
              "same_verdicts": sum(bool(r["same_verdicts_as_gt_pose"]) for r in rows) if verdicts else None,
              "seconds_median": round(float(np.median(secs)), 3) if secs else None,
              "seconds_max": round(float(np.max(secs)), 3) if secs else None})
    return {"benchmark": "pose_initial_scene", "scene": str(Path(scene)), "detector": detector,
            "min_visible": min_visible, "success": "ADD (ADD-S if symmetric) < 10 % of the diameter",
            "summary": s, "objects": rows}
