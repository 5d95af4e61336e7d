"""What :func:`~twinspect.evaluate.defects.evaluate_dataset` reads besides the annotations, checked field by field.

Result files (``results/NNNNNN.json`` of ``twinspect inspect --dataset``), the synthetic ground truth of a scene
(``scene_info.json``), and the match between predictions and ground truth: the same dataset (the predictions' run
manifest, when they have one) and the same frames (every ground-truth image predicted, with its size; no
predicted image the ground truth lacks). Every problem raises :class:`DataFormatError` naming the file and field.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from twinspect.core.errors import DataFormatError

__all__ = ["read_result", "read_scene_truth", "check_same_dataset", "check_same_frames", "LABELS", "CATEGORIES"]

CATEGORIES = ("deformation", "crack", "existence", "position", "type", "color")
LABELS = ("ok", *CATEGORIES, "unknown")


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _index(value: Any, n: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < n


def _bad(path: Path, field: str, expected: str, got: Any) -> DataFormatError:
    text = repr(got)
    return DataFormatError(f"{path}: {field}: expected {expected}, got {text if len(text) < 80 else text[:77] + '...'}")


def _check_pose(path: Path, pose: Any) -> None:
    if pose is None:
        return
    if not isinstance(pose, dict):
        raise _bad(path, "pose", "null or an object {R, t_mm}", pose)
    for key, n in (("R", 9), ("t_mm", 3)):
        v = pose.get(key)
        if not isinstance(v, list) or len(v) != n or not all(_number(x) and math.isfinite(x) for x in v):
            raise _bad(path, f"pose.{key}", f"{n} finite numbers", v)


def read_result(path: Path, n_parts: int) -> dict[str, Any]:
    """Read and check one result file: ``verdicts`` (part index, verdict, score), ``pose``, ``timings_ms``.

    Parameters
    ----------
    path : Path
        ``results/NNNNNN.json``.
    n_parts : int
        Number of parts of the assembly (part indices must lie below it).

    Returns
    -------
    dict
        The record.
    """
    from twinspect.io.jsonio import load_json

    res = load_json(path, what="result file")
    if not isinstance(res, dict):
        raise _bad(path, "(top level)", "an object (a twinspect result record)", type(res).__name__)
    verdicts = res.get("verdicts")
    if not isinstance(verdicts, list):
        raise _bad(path, "verdicts", "a list of per-part verdicts", verdicts)
    for i, v in enumerate(verdicts):
        if not isinstance(v, dict):
            raise _bad(path, f"verdicts[{i}]", "an object {part_index, verdict, score}", v)
        if not _index(v.get("part_index"), n_parts):
            raise _bad(path, f"verdicts[{i}].part_index", f"a part index 0..{n_parts - 1}", v.get("part_index"))
        if v.get("verdict") not in LABELS:
            raise _bad(path, f"verdicts[{i}].verdict", f"one of {', '.join(LABELS)}", v.get("verdict"))
        if "score" in v and not (_number(v["score"]) and math.isfinite(v["score"])):
            raise _bad(path, f"verdicts[{i}].score", "a finite number", v["score"])
        evidence = v.get("evidence")
        if evidence is not None and not isinstance(evidence, dict):
            raise _bad(path, f"verdicts[{i}].evidence", "an object", evidence)
        limits = (evidence or {}).get("limits")
        if limits is not None and not isinstance(limits, dict):
            raise _bad(path, f"verdicts[{i}].evidence.limits", "an object of detection limits", limits)
    timings = res.get("timings_ms", {})
    if not isinstance(timings, dict) or not all(_number(t) for t in timings.values()):
        raise _bad(path, "timings_ms", "an object of numbers (ms per stage)", timings)
    if "peak_rss_mb" in res and res["peak_rss_mb"] is not None and not _number(res["peak_rss_mb"]):
        raise _bad(path, "peak_rss_mb", "a number", res["peak_rss_mb"])
    _check_pose(path, res.get("pose"))
    return res


def _part_index(path: Path, where: str, d: dict, n_parts: int, coil_key: str, part_key: str) -> int:
    """A ``scene_info.json`` defect's part index: ``part_key`` (0..n-1) and/or ``coil_key`` (the motor's coil
    number, part = coil + 1); each present one checked, and they must agree."""
    if coil_key not in d and part_key not in d:
        raise _bad(path, f"{where}.{part_key}", f"a part index 0..{n_parts - 1}", None)
    index = None
    if coil_key in d:
        if not _index(d[coil_key], n_parts - 1):
            raise _bad(path, f"{where}.{coil_key}", f"a coil number 0..{n_parts - 2}", d[coil_key])
        index = d[coil_key] + 1
    if part_key in d:
        if not _index(d[part_key], n_parts):
            raise _bad(path, f"{where}.{part_key}", f"a part index 0..{n_parts - 1}", d[part_key])
        if index is not None and d[part_key] != index:
            raise _bad(path, f"{where}.{part_key}", f"{index} ({coil_key} {index - 1} + 1)", d[part_key])
        index = d[part_key]
    assert index is not None
    return int(index)


def read_scene_truth(scene: Path, n_parts: int) -> tuple[dict[int, str], bool]:
    """Per part index the scene's ground-truth category (``scene_info.json`` of ``twinspect synth``) and whether
    the scene is defect-free; ``({}, False)`` when the scene has no such file."""
    from twinspect.io.jsonio import load_json

    path = scene / "scene_info.json"
    if not path.exists():
        return {}, False
    info = load_json(path, what="scene info file")
    if not isinstance(info, dict):
        raise _bad(path, "(top level)", "an object with 'defects'", type(info).__name__)
    defects = info.get("defects", [])
    if not isinstance(defects, list):
        raise _bad(path, "defects", "a list", defects)
    truth: dict[int, str] = {}
    for i, d in enumerate(defects):
        if not isinstance(d, dict):
            raise _bad(path, f"defects[{i}]", "an object {category, part} (or {category, coil})", d)
        if d.get("category") not in CATEGORIES:
            raise _bad(path, f"defects[{i}].category", f"one of {', '.join(CATEGORIES)}", d.get("category"))
        truth[_part_index(path, f"defects[{i}]", d, n_parts, "coil", "part")] = d["category"]
        if d["category"] == "type":
            truth[_part_index(path, f"defects[{i}]", d, n_parts, "swapped_with", "swapped_with_part")] = "type"
    return truth, bool(info) and not defects


def check_same_dataset(dataset: Path, predictions: Path) -> None:
    """Refuse predictions whose run manifest was made for another dataset (no manifest: nothing to check)."""
    from twinspect.io.jsonio import load_json
    from twinspect.io.manifest import MANIFEST_FILE, dataset_identity

    path = predictions / MANIFEST_FILE
    if not path.exists():
        return
    manifest = load_json(path, what="run manifest")
    made_for = manifest.get("dataset", {}) if isinstance(manifest, dict) else {}
    if not isinstance(made_for, dict) or not isinstance(made_for.get("sha256"), str):
        raise _bad(path, "dataset.sha256", "the identity of the inspected dataset", made_for)
    scenes = [p.name for p in sorted((dataset / "scenes").glob("[0-9]*")) if p.is_dir()]
    ours = dataset_identity(dataset, scenes)
    if made_for["sha256"] != ours["sha256"]:
        raise DataFormatError(
            f"{predictions}: predictions of another dataset ({made_for.get('path')}, id {made_for['sha256'][:12]}), "
            f"not of {dataset} (id {ours['sha256'][:12]}); run twinspect inspect --dataset {dataset} --out DIR")


def check_same_frames(gt_file, pred_file, gt_path: Path, pred_path: Path) -> list[int]:
    """The ids of the ground-truth images that ``pred_file`` lacks; raise when it predicts an image the ground
    truth does not have, or one of another size or BOP id."""
    gt = {im.id: im for im in gt_file.images}
    missing = []
    for im in pred_file.images:
        ref = gt.get(im.id)
        if ref is None:
            raise DataFormatError(f"{pred_path}: images: image {im.id} (scene {im.scene_id}, im {im.im_id}) is not "
                                  f"in the ground truth {gt_path} (images {sorted(gt)[:10]}); predictions and ground "
                                  "truth describe different frames")
        if (im.scene_id, im.im_id, im.width, im.height) != (ref.scene_id, ref.im_id, ref.width, ref.height):
            raise DataFormatError(
                f"{pred_path}: images: image {im.id} is scene {im.scene_id} im {im.im_id}, {im.width}x{im.height} "
                f"px; the ground truth {gt_path} has scene {ref.scene_id} im {ref.im_id}, {ref.width}x{ref.height} "
                "px; predictions and ground truth describe different frames")
    have = {im.id for im in pred_file.images}
    missing = [i for i in sorted(gt) if i not in have]
    return missing
