"""Defect evaluation against ground truth (paper §4.3, Table 1) and per-part verdict scores.

Predictions use the ground-truth format (``defects.json`` per scene, with ``score``) plus one result JSON per
frame (``results/NNNNNN.json``: pose, per-part verdicts, timings), written by ``twinspect inspect --dataset``.
"""

from __future__ import annotations

import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twinspect.core.errors import DataFormatError
from twinspect.evaluate.inputs import CATEGORIES, LABELS, check_same_dataset, check_same_frames, read_result
from twinspect.evaluate.inputs import read_scene_truth as _scene_truth
from twinspect.evaluate.resolvable import defect_part, defect_size, part_radii_mm, resolvable

__all__ = ["mask_iou", "image_ious", "category_mean_iou", "verdict_scores", "evaluate_dataset", "CATEGORIES",
           "combine_views"]


def mask_iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """Intersection over union of two boolean masks (1.0 when both are empty)."""
    union = np.logical_or(pred, gt).sum()
    return 1.0 if union == 0 else float(np.logical_and(pred, gt).sum() / union)


def _masks_by_category(defect_file, tree) -> dict[int, dict[str, np.ndarray]]:
    from twinspect.annotations import segmentation_to_mask

    sizes = {im.id: (im.height, im.width) for im in defect_file.images}
    out: dict[int, dict[str, np.ndarray]] = defaultdict(dict)
    for ann in defect_file.annotations:
        h, w = sizes[ann.image_id]
        name = tree.get(ann.category_id).name
        m = segmentation_to_mask(ann.segmentation.model_dump() if hasattr(ann.segmentation, "model_dump")
                                 else ann.segmentation, h, w)
        prev = out[ann.image_id].get(name)
        out[ann.image_id][name] = m if prev is None else (prev | m)
    return out


def image_ious(gt_masks: dict, pred_masks: dict) -> dict[str, list[float]]:
    """Per category, the IoU of every image with ground truth of that category: the union of its predictions of
    that category against the union of its annotations (no prediction: IoU 0)."""
    ious: dict[str, list[float]] = defaultdict(list)
    for key, cats in gt_masks.items():
        for cat, gm in cats.items():
            pm = pred_masks.get(key, {}).get(cat)
            ious[cat].append(mask_iou(pm if pm is not None else np.zeros_like(gm), gm))
    return ious


def category_mean_iou(gt_masks: dict, pred_masks: dict) -> dict[str, dict]:
    """Table 1 protocol: per image and category with ground truth, IoU of the union of predictions of that
    category with the union of annotations; averaged per category."""
    return _mean_ious(image_ious(gt_masks, pred_masks))


def _mean_ious(ious: dict[str, list[float]]) -> dict[str, dict]:
    return {c: {"mean_iou": float(np.mean(v)), "n_images": len(v)} for c, v in sorted(ious.items())}


def _gt_part_labels(defect_file, tree) -> dict[int, dict[int | tuple[str, str], str]]:
    """Per image: part index -> ground-truth category (type swaps mark both parts)."""
    labels: dict[int, dict[int | tuple[str, str], str]] = defaultdict(dict)
    for ann in defect_file.annotations:
        name = tree.get(ann.category_id).name
        labels[ann.image_id][ann.part.index] = name
        other = getattr(ann.attributes, "swapped_with", None) if ann.attributes is not None else None
        if name == "type" and other is not None:
            labels[ann.image_id][("name", str(other))] = name
    return labels


def verdict_scores(pairs: list[tuple[str, str]]) -> dict:
    """Precision / recall / F1 per category and the confusion matrix from (gt, predicted) label pairs."""
    conf = {g: dict.fromkeys(LABELS, 0) for g in LABELS}
    for g, p in pairs:
        conf[g][p] += 1
    per = {}
    for c in CATEGORIES:
        tp = conf[c][c]
        fp = sum(conf[g][c] for g in LABELS if g != c)
        fn = sum(conf[c][p] for p in LABELS if p != c)
        prec = tp / (tp + fp) if tp + fp else (1.0 if fn == 0 else 0.0)
        rec = tp / (tp + fn) if tp + fn else 1.0
        f1 = 2 * prec * rec / (prec + rec) if prec + rec else 0.0
        per[c] = {"precision": prec, "recall": rec, "f1": f1, "support": tp + fn, "predicted": tp + fp}
    supported = [v["f1"] for v in per.values() if v["support"] > 0]
    return {"per_category": per, "mean_f1": float(np.mean(supported)) if supported else None,
            "confusion": conf, "labels": list(LABELS)}


def combine_views(verdicts_per_view: list[dict[int, tuple[str, float]]]) -> dict[int, str]:
    """One verdict per part from several views: the defect with the highest summed score among views that
    judged the part; ``ok`` when the views that could judge it say ok; ``unknown`` when none could."""
    parts = set().union(*[v.keys() for v in verdicts_per_view]) if verdicts_per_view else set()
    out = {}
    for p in parts:
        votes: dict[str, float] = defaultdict(float)
        for v in verdicts_per_view:
            if p in v and v[p][0] != "unknown":
                votes[v[p][0]] += v[p][1]
        if not votes:
            out[p] = "unknown"
            continue
        defects = {k: s for k, s in votes.items() if k != "ok"}
        n_judged = sum(1 for v in verdicts_per_view if p in v and v[p][0] != "unknown")
        n_defect = sum(1 for v in verdicts_per_view if p in v and v[p][0] not in ("ok", "unknown"))
        out[p] = max(defects, key=lambda k: defects[k]) if defects and n_defect * 2 >= n_judged else "ok"
    return out


def _pct(values, q):
    return float(np.percentile(values, q)) if len(values) else None


@dataclass
class _Tally:
    """What :func:`evaluate_dataset` collects over the scenes."""

    ious: dict = field(default_factory=lambda: defaultdict(list))
    pairs: list = field(default_factory=list)
    clean_frames: list = field(default_factory=list)
    pose_rows: list = field(default_factory=list)
    timings: dict = field(default_factory=lambda: defaultdict(list))
    scene_pairs: list = field(default_factory=list)
    peak_rss: list = field(default_factory=list)
    missing: list = field(default_factory=list)
    # over the defects the frame resolves (twinspect.evaluate.resolvable): pairs and IoUs without the others
    resolved_pairs: list = field(default_factory=list)
    below_limit: list = field(default_factory=list)  # (scene, image, category) of defects below the frame's limits
    resolved_ious: dict = field(default_factory=lambda: defaultdict(list))
    radii: list = field(default_factory=list)  # per part, mm (what a turn moves its rim by)


def _scene_sizes(scene: Path, radii: list[float]) -> dict[int, tuple[str, dict[str, float]]]:
    """Per defective part: its category and true size (:func:`~twinspect.evaluate.resolvable.defect_size`)."""
    from twinspect.io.jsonio import load_json

    path = scene / "scene_info.json"
    info = load_json(path, what="scene info file") if path.exists() else {}  # checked by read_scene_truth
    out = {}
    for d in info.get("defects", []):
        p = defect_part(d)
        out[p] = (d["category"], defect_size(d, radii[p] if 0 <= p < len(radii) else 0.0))
    return out


def _below_limits(res: dict, sizes: dict[int, tuple[str, dict[str, float]]]) -> set[int]:
    """The defective parts whose true size is below the limits this frame's result records for them."""
    limits = {v["part_index"]: (v.get("evidence") or {}).get("limits") for v in res["verdicts"]}
    return {p for p, (cat, size) in sizes.items() if not resolvable(cat, size, limits.get(p))}


def _add_view(tally: _Tally, res: dict, labels: dict, defect_free: bool, gt_pose, pts,
              below: frozenset[int] | set[int] = frozenset(), key: tuple[int, int] = (-1, -1)) -> dict:
    """Count one frame's result: verdict pairs, timings, memory, pose error; return its view for combining."""
    from twinspect.core.pose import Pose
    from twinspect.evaluate.pose_metrics import add, rotation_error_deg, translation_error_mm

    view, any_defect = {}, False
    for v in res["verdicts"]:
        p = v["verdict"]
        gt = labels.get(v["part_index"], "ok")
        tally.pairs.append((gt, p))
        if v["part_index"] in below:
            tally.below_limit.append((*key, gt))
        else:
            tally.resolved_pairs.append((gt, p))
        view[v["part_index"]] = (p, float(v.get("score", 1.0)))
        any_defect |= p in CATEGORIES
    if defect_free:
        tally.clean_frames.append(any_defect)
    for k, t in res.get("timings_ms", {}).items():
        tally.timings[k].append(t)
    if "total" in res.get("timings_ms", {}):
        tally.timings[f"total[{res.get('pose_source', 'unknown')}]"].append(res["timings_ms"]["total"])
    if res.get("peak_rss_mb"):
        tally.peak_rss.append(res["peak_rss_mb"])
    if res.get("pose") is not None and gt_pose is not None:
        est = Pose(np.reshape(res["pose"]["R"], (3, 3)), res["pose"]["t_mm"])
        tally.pose_rows.append((add(est, gt_pose, pts), rotation_error_deg(est.R, gt_pose.R),
                                translation_error_mm(est.t_mm, gt_pose.t_mm), res.get("pose_source", "")))
    elif res.get("pose") is None:
        tally.pose_rows.append((np.inf, np.inf, np.inf, res.get("pose_source", "failed")))
    return view


def _missing_frames(scene: Path, gt_file, pred_file, predictions: Path, n_parts: int
                    ) -> tuple[list[int], dict[int, dict]]:
    """The ground-truth image ids without a prediction (absent from the predicted defects.json, or without a
    result file), and the checked result of every other image."""
    gt_path = scene / "defects.json"
    pred_path = predictions / "scenes" / scene.name / "defects.json"
    if pred_file is None:
        return [im.id for im in gt_file.images], {}
    missing = set(check_same_frames(gt_file, pred_file, gt_path, pred_path))
    results = {}
    for im in gt_file.images:
        res_path = predictions / "scenes" / scene.name / "results" / f"{im.im_id:06d}.json"
        if im.id in missing:
            continue
        if not res_path.is_file():
            missing.add(im.id)
            continue
        res = read_result(res_path, n_parts)
        for key, want in (("scene_id", im.scene_id), ("im_id", im.im_id)):
            if key in res and res[key] != want:
                raise DataFormatError(f"{res_path}: {key}: expected {want} (the ground truth's image {im.id}), got "
                                      f"{res[key]!r}; predictions and ground truth describe different frames")
        results[im.id] = res
    return sorted(missing), results


def _add_scene(tally: _Tally, scene: Path, predictions: Path, tree, model, pts, allow_missing: bool) -> None:
    from twinspect.annotations import read_defects
    from twinspect.io.bop import read_scene_gt

    names = [p.name for p in model.parts]
    gt_file = read_defects(scene / "defects.json", tree, parts=names)
    pred_path = predictions / "scenes" / scene.name / "defects.json"
    pred_file = read_defects(pred_path, tree, parts=names) if pred_path.is_file() else None
    missing, results = _missing_frames(scene, gt_file, pred_file, predictions, len(names))
    if missing:
        what = "the whole scene" if pred_file is None else f"images {missing[:10]}"
        if not allow_missing:
            raise DataFormatError(f"{predictions / 'scenes' / scene.name}: no prediction for {what} of scene "
                                  f"{scene.name}; run twinspect inspect --dataset, or pass --allow-missing to score "
                                  "the rest and report these frames as missing")
        tally.missing.append({"scene_id": int(scene.name), "image_ids": missing})
    gt_masks = {k: m for k, m in _masks_by_category(gt_file, tree).items() if k in results}
    pred_masks = _masks_by_category(pred_file, tree) if pred_file is not None else {}
    for cat, values in image_ious(gt_masks, pred_masks).items():  # per scene: no masks kept over the dataset
        tally.ious[cat] += values
    gt_labels = _gt_part_labels(gt_file, tree)
    scene_gt = read_scene_gt(scene / "scene_gt.json")
    truth, defect_free = _scene_truth(scene, len(names))
    sizes = _scene_sizes(scene, tally.radii)
    name_to_index = {p.name: p.index for p in model.parts}
    views: list[dict] = []
    skip: set[tuple[int, str]] = set()  # (image id, category) of defects below the frame's limits, out of the IoU
    for im in gt_file.images:
        if im.id not in results:
            continue
        labels = {name_to_index.get(k[1], -1) if isinstance(k, tuple) else k: v
                  for k, v in gt_labels.get(im.id, {}).items()}
        gt_pose = scene_gt[im.im_id][0].pose if scene_gt.get(im.im_id) else None
        below = _below_limits(results[im.id], sizes)
        skip.update((im.id, c) for c in {labels.get(p) for p in below} if c is not None)
        views.append(_add_view(tally, results[im.id], labels, defect_free, gt_pose, pts, below,
                               (int(scene.name), im.im_id)))
    resolved_gt = {k: {c: m for c, m in cats.items() if (k, c) not in skip} for k, cats in gt_masks.items()}
    for cat, values in image_ious(resolved_gt, pred_masks).items():
        tally.resolved_ious[cat] += values
    if not views:
        return
    combined = combine_views(views)
    for part in range(len(model.parts)):
        tally.scene_pairs.append((truth.get(part, "ok"), combined.get(part, "unknown")))


def _resolvable_report(tally: _Tally) -> dict:
    """The figures over the defects each frame resolves, and how many views of each category fell below."""
    below: dict[str, int] = defaultdict(int)
    for *_, cat in tally.below_limit:
        below[cat] += 1
    return {"mean_iou": _mean_ious(tally.resolved_ious), "verdicts": verdict_scores(tally.resolved_pairs),
            "views_below_limit": dict(sorted(below.items())),
            "note": "defects whose true size (scene_info.json) is below the detection limits that the frame's result "
                    "records for the part are left out (twinspect.evaluate.resolvable)"}


def _report(tally: _Tally, dataset: Path, predictions: Path, n_scenes: int, diameter_mm: float) -> dict:
    rows = tally.pose_rows
    adds = np.array([r[0] for r in rows]) if rows else np.zeros(0)
    clean = tally.clean_frames
    return {
        "dataset": str(dataset), "predictions": str(predictions), "n_scenes": n_scenes,
        "mean_iou": _mean_ious(tally.ious),
        "verdicts": verdict_scores(tally.pairs),
        "scene_verdicts": verdict_scores(tally.scene_pairs),
        "scene_part_accuracy": float(np.mean([g == p for g, p in tally.scene_pairs])) if tally.scene_pairs else None,
        "defect_free_frames": len(clean),
        "defect_free_frames_with_false_defect": float(np.mean(clean)) if clean else None,
        "pose": {
            "n": len(rows),
            "failed": int(np.sum(~np.isfinite(adds))),
            "add_mm_median": _pct(adds[np.isfinite(adds)], 50),
            "add_mm_p95": _pct(adds[np.isfinite(adds)], 95),
            "success_add_10pct_diameter": float(np.mean(adds < 0.1 * diameter_mm)) if len(adds) else None,
            "success_add_1mm": float(np.mean(adds < 1.0)) if len(adds) else None,
            "rot_deg_median": _pct([r[1] for r in rows if np.isfinite(r[1])], 50),
            "trans_mm_median": _pct([r[2] for r in rows if np.isfinite(r[2])], 50),
        },
        "latency_ms": {k: {"median": _pct(v, 50), "p95": _pct(v, 95), "n": len(v)}
                       for k, v in sorted(tally.timings.items())},
        "resolvable": _resolvable_report(tally),
        "peak_rss_mb": max(tally.peak_rss) if tally.peak_rss else None,
        "n_frames": len(rows),
        "missing": {"frames": sum(len(m["image_ids"]) for m in tally.missing), "scenes": tally.missing},
    }


def evaluate_dataset(dataset: str | os.PathLike[str], predictions: str | os.PathLike[str], progress=None,
                     allow_missing: bool = False) -> dict:
    """Compare a prediction folder with a dataset's ground truth; return every number as a dict.

    Parameters
    ----------
    dataset : path
        The dataset with ground truth (``scenes/NNNNNN/defects.json``, ``scene_gt.json``).
    predictions : path
        Output of ``twinspect inspect --dataset``: per scene ``defects.json`` and ``results/NNNNNN.json``.
    progress : callable, optional
        ``progress(label, done, total)`` after every scene.
    allow_missing : bool
        Score the frames that have predictions and report the others under ``missing`` (never as "no
        defect"); without it a ground-truth frame without a prediction is an error.

    Raises
    ------
    DataFormatError
        Predictions of another dataset (their run manifest), of other frames, missing ones (without
        ``allow_missing``), or a malformed result, annotation or scene file (naming it and the field).
    """
    from twinspect.annotations import CategoryTree
    from twinspect.cad.loaders import load_assembly

    dataset, predictions = Path(dataset), Path(predictions)
    if not predictions.is_dir():
        raise DataFormatError(f"{predictions}: predictions folder not found; run twinspect inspect --dataset")
    check_same_dataset(dataset, predictions)
    tree = CategoryTree.for_dataset(dataset)
    model = load_assembly(dataset / "models" / "assembly.json")
    pts = model.sample_points(2000, seed=0)
    scenes = sorted(p for p in (dataset / "scenes").glob("[0-9]*") if p.is_dir())
    if not scenes:
        raise DataFormatError(f"{dataset}: no scenes/NNNNNN folders found")
    tally = _Tally(radii=part_radii_mm(model))
    for n_scene, scene in enumerate(scenes):
        _add_scene(tally, scene, predictions, tree, model, pts, allow_missing)
        if progress:
            progress("evaluate", n_scene + 1, len(scenes))
    return _report(tally, dataset, predictions, len(scenes), model.diameter_mm)
