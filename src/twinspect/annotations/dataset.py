"""Dataset-level operations on defect annotations: validate, count, flatten to one COCO file.

Dataset layout (BOP scenes plus one ``defects.json`` per scene)::

    DATASET/
      dataset_info.json        # optional here; 'format_version' is checked when present
      defect_categories.json   # optional user category nodes
      scenes/000000/rgb/000000.png ... defects.json
"""

from __future__ import annotations

import os
import struct
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twinspect.annotations.categories import USER_CATEGORIES_FILE, CategoryTree, check_category_file
from twinspect.annotations.io import DEFECTS_FILE, check_defects, read_defects
from twinspect.annotations.issues import ValidationIssue
from twinspect.annotations.schema import FORMAT_VERSION, DefectFile
from twinspect.core.errors import AnnotationError

__all__ = [
    "DATASET_INFO_FILE",
    "SCENES_DIR",
    "ValidationReport",
    "scene_dirs",
    "read_format_version",
    "validate_dataset",
    "dataset_stats",
    "to_flat_coco",
]

DATASET_INFO_FILE = "dataset_info.json"
ASSEMBLY_FILE = "models/assembly.json"
SCENES_DIR = "scenes"
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass(frozen=True)
class ValidationReport:
    """Result of :func:`validate_dataset`.

    Parameters
    ----------
    root : Path
        The dataset folder.
    issues : tuple of ValidationIssue
        Every problem found (empty when the dataset is valid).
    files_checked : int
        Number of annotation and category files read.
    """

    root: Path
    issues: tuple[ValidationIssue, ...]
    files_checked: int

    @property
    def ok(self) -> bool:
        """Whether no issue was found."""
        return not self.issues

    def lines(self) -> list[str]:
        """The issues, one line each."""
        return [str(issue) for issue in self.issues]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form: ``{"root", "ok", "files_checked", "issues": [...]}``."""
        return {
            "root": str(self.root),
            "ok": self.ok,
            "files_checked": self.files_checked,
            "issues": [issue.to_dict() for issue in self.issues],
        }


def _require_dir(root: str | os.PathLike[str]) -> Path:
    path = Path(root)
    if not path.is_dir():
        raise AnnotationError(f"{path}: expected a dataset folder, got no such folder")
    return path


def scene_dirs(root: str | os.PathLike[str]) -> list[Path]:
    """The scene folders ``root/scenes/*``, sorted by name (empty when there is no ``scenes/``)."""
    scenes = Path(root) / SCENES_DIR
    if not scenes.is_dir():
        return []
    return sorted(p for p in scenes.iterdir() if p.is_dir())


def _version_issue(version: Any, file: str) -> ValidationIssue | None:
    major = FORMAT_VERSION.split(".")[0]
    if str(version).split(".")[0] != major:
        msg = f"expected a {major}.x version of the defect format (this is {FORMAT_VERSION}), got {version!r}"
        return ValidationIssue(file, "format_version", msg)
    return None


def read_format_version(root: str | os.PathLike[str]) -> str | None:
    """``format_version`` of ``root/dataset_info.json``, or ``None`` when absent or unreadable."""
    from twinspect.io.jsonio import load_json

    try:
        info = load_json(Path(root) / DATASET_INFO_FILE, error=AnnotationError)
    except AnnotationError:
        return None
    version = info.get("format_version") if isinstance(info, dict) else None
    return None if version is None else str(version)


def _check_info(root: Path) -> list[ValidationIssue]:
    from twinspect.io.jsonio import load_json

    path = root / DATASET_INFO_FILE
    if not path.is_file():
        return []
    try:
        info = load_json(path, error=AnnotationError, what="dataset info file")
    except AnnotationError as exc:
        problem = str(exc).removeprefix(f"{path}: ")
        return [ValidationIssue(str(path), "(file)", f"expected a readable JSON file, got: {problem}")]
    if not isinstance(info, dict):
        return [ValidationIssue(str(path), "(root)", f"expected a JSON object, got {type(info).__name__}")]
    if "format_version" not in info:
        return []
    issue = _version_issue(info["format_version"], str(path))
    return [issue] if issue else []


def _png_size(path: Path) -> tuple[int, int] | None:
    """``(width, height)`` from a PNG header, ``None`` when the file is not a PNG."""
    with path.open("rb") as fh:
        head = fh.read(24)
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        return None
    width, height = struct.unpack(">II", head[16:24])
    return int(width), int(height)


def _check_scene_images(defect_file: DefectFile, scene_dir: Path, file: str) -> list[ValidationIssue]:
    issues: list[ValidationIssue] = []
    scene_id = int(scene_dir.name) if scene_dir.name.isdigit() else None
    for index, image in enumerate(defect_file.images):
        where = f"images[{index}]"
        if scene_id is not None and image.scene_id != scene_id:
            msg = f"expected the id of scene folder {scene_dir.name!r} ({scene_id}), got {image.scene_id}"
            issues.append(ValidationIssue(file, f"{where}.scene_id", msg))
        path = scene_dir / image.file_name
        if not path.is_file():
            msg = f"expected image {image.id} on disk at {path}, got no such file"
            issues.append(ValidationIssue(file, f"{where}.file_name", msg))
            continue
        if path.suffix.lower() != ".png":
            continue
        size = _png_size(path)
        if size is None:
            msg = f"expected {path} to be a PNG image, got a file without a PNG header"
            issues.append(ValidationIssue(file, f"{where}.file_name", msg))
        elif size != (image.width, image.height):
            msg = (
                f"expected the size of {image.file_name} ({size[0]}x{size[1]}), got "
                f"{image.width}x{image.height}"
            )
            for key, listed, actual in (("width", image.width, size[0]), ("height", image.height, size[1])):
                if listed != actual:
                    issues.append(ValidationIssue(file, f"{where}.{key}", msg))
    return issues


def _part_names(root: Path) -> tuple[list[str] | None, list[ValidationIssue]]:
    """The part names of ``root/models/assembly.json`` in index order (``None`` without the file)."""
    from twinspect.io.jsonio import load_json

    path = root / ASSEMBLY_FILE
    if not path.is_file():
        return None, []
    try:
        spec = load_json(path, error=AnnotationError, what="assembly file")
    except AnnotationError as exc:
        return None, [ValidationIssue(str(path), "(file)", f"expected a readable JSON file, got: "
                                      f"{str(exc).removeprefix(f'{path}: ')}")]
    parts = spec.get("parts") if isinstance(spec, dict) else None
    names = [p.get("name") for p in parts if isinstance(p, dict)] if isinstance(parts, list) else []
    if not names or not all(isinstance(n, str) for n in names) or len(names) != len(parts or []):
        msg = "expected a list of parts with names (to check the annotations' part references), got none"
        return None, [ValidationIssue(str(path), "parts", msg)]
    return [str(n) for n in names], []


def validate_dataset(root: str | os.PathLike[str]) -> ValidationReport:
    """Validate every annotation file of a dataset and collect all problems.

    Checks ``dataset_info.json``'s ``format_version`` (when present), ``defect_categories.json``
    (duplicates, unknown parents, cycles), then every ``scenes/*/defects.json`` in full
    (:func:`twinspect.annotations.validation.check_defect_data`) and, for each valid file, that its
    images exist on disk with the listed size and scene id. With ``models/assembly.json`` every
    annotation's ``part`` must name a part of the assembly (index and name). When the category file is
    invalid the annotation files are not checked (they cannot be judged without the tree).

    Parameters
    ----------
    root : path
        The dataset folder.

    Returns
    -------
    ValidationReport

    Raises
    ------
    AnnotationError
        When ``root`` is not a folder.
    """
    root = _require_dir(root)
    issues = _check_info(root)
    files_checked = 0
    user_file = root / USER_CATEGORIES_FILE
    if user_file.is_file():
        files_checked += 1
    tree, cat_issues = check_category_file(user_file if user_file.is_file() else None)
    if tree is None:
        return ValidationReport(root, (*issues, *cat_issues), files_checked)
    scenes = scene_dirs(root)
    if not scenes:
        msg = "expected a scenes/ folder with one sub-folder per scene, got none"
        issues.append(ValidationIssue(str(root / SCENES_DIR), "(folder)", msg))
    parts, part_issues = _part_names(root)
    issues.extend(part_issues)
    for scene_dir in scenes:
        path = scene_dir / DEFECTS_FILE
        defect_file, file_issues = check_defects(path, tree, parts)
        files_checked += 1
        issues.extend(file_issues)
        if defect_file is not None:
            issues.extend(_check_scene_images(defect_file, scene_dir, str(path)))
    return ValidationReport(root, tuple(issues), files_checked)


def _load_scenes(root: Path, tree: CategoryTree) -> list[tuple[Path, DefectFile]]:
    scenes = scene_dirs(root)
    if not scenes:
        raise AnnotationError(f"{root / SCENES_DIR}: expected a folder with one sub-folder per scene, got none")
    return [(scene_dir, read_defects(scene_dir / DEFECTS_FILE, tree)) for scene_dir in scenes]


def dataset_stats(root: str | os.PathLike[str]) -> dict[str, Any]:
    """Counts of a dataset's images and defects.

    Parameters
    ----------
    root : path
        The dataset folder; every ``defects.json`` must validate.

    Returns
    -------
    dict
        JSON-ready, with keys ``format_version`` (of ``dataset_info.json``, or None), ``scenes``,
        ``images``, ``annotations``, ``predictions`` (annotations with a score),
        ``annotations_per_category`` (every category of the tree, by id),
        ``annotations_per_supercategory`` (every root), ``annotations_per_scene`` (by folder name),
        ``images_with_multiple_logical`` / ``scenes_with_multiple_logical`` (images, scenes with two
        or more annotations of polygon-geometry categories), ``defect_free_images``,
        ``defect_free_scenes`` (no annotation at all) and ``mean_area_px_per_category`` (categories
        with at least one annotation; mean ``area`` in pixels).

    Raises
    ------
    AnnotationError
        When the dataset or one of its files is invalid.
    """
    root = _require_dir(root)
    tree = CategoryTree.for_dataset(root)
    scenes = _load_scenes(root, tree)
    per_category: Counter[int] = Counter()
    area_sum: defaultdict[int, float] = defaultdict(float)
    per_scene: dict[str, int] = {}
    n_images = n_annotations = n_predictions = 0
    images_multi_logical = scenes_multi_logical = defect_free_images = defect_free_scenes = 0
    for scene_dir, defect_file in scenes:
        n_images += len(defect_file.images)
        per_scene[scene_dir.name] = len(defect_file.annotations)
        n_annotations += len(defect_file.annotations)
        logical_per_image: Counter[int] = Counter()
        annotated_images: set[int] = set()
        for ann in defect_file.annotations:
            per_category[ann.category_id] += 1
            area_sum[ann.category_id] += ann.area
            annotated_images.add(ann.image_id)
            n_predictions += ann.score is not None
            if tree.geometry_of(ann.category_id) == "polygon":
                logical_per_image[ann.image_id] += 1
        images_multi_logical += sum(1 for n in logical_per_image.values() if n >= 2)
        scenes_multi_logical += sum(logical_per_image.values()) >= 2
        defect_free_images += sum(1 for img in defect_file.images if img.id not in annotated_images)
        defect_free_scenes += not defect_file.annotations
    per_root = {root_cat.name: 0 for root_cat in tree.roots}
    for cat_id, count in per_category.items():
        per_root[tree.root_of(cat_id).name] += count
    return {
        "format_version": read_format_version(root),
        "scenes": len(scenes),
        "images": n_images,
        "annotations": n_annotations,
        "predictions": n_predictions,
        "annotations_per_category": {c.name: per_category.get(c.id, 0) for c in tree},
        "annotations_per_supercategory": per_root,
        "annotations_per_scene": per_scene,
        "images_with_multiple_logical": images_multi_logical,
        "scenes_with_multiple_logical": int(scenes_multi_logical),
        "defect_free_images": defect_free_images,
        "defect_free_scenes": int(defect_free_scenes),
        "mean_area_px_per_category": {
            c.name: area_sum[c.id] / per_category[c.id] for c in tree if per_category.get(c.id, 0)
        },
    }


def to_flat_coco(root: str | os.PathLike[str]) -> dict[str, Any]:
    """One COCO dict for the whole dataset (loadable with ``pycocotools.coco.COCO``).

    Image and annotation ids are renumbered from 1 in scene order; ``file_name`` becomes relative to
    the dataset root (``scenes/000000/rgb/000000.png``); ``scene_id`` and ``im_id`` are kept on the
    images so that every entry can be traced back; ``categories`` is the dataset's whole tree.

    Parameters
    ----------
    root : path
        The dataset folder; every ``defects.json`` must validate.

    Returns
    -------
    dict
        ``{"info", "images", "annotations", "categories"}``.

    Raises
    ------
    AnnotationError
        When the dataset or one of its files is invalid.
    """
    root = _require_dir(root)
    tree = CategoryTree.for_dataset(root)
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    for scene_dir, defect_file in _load_scenes(root, tree):
        new_ids: dict[int, int] = {}
        for image in defect_file.images:
            entry = image.model_dump(mode="json")
            new_ids[image.id] = entry["id"] = len(images) + 1
            entry["file_name"] = (scene_dir.relative_to(root) / image.file_name).as_posix()
            images.append(entry)
        for ann in defect_file.annotations:
            entry = ann.model_dump(mode="json")
            entry["id"] = len(annotations) + 1
            entry["image_id"] = new_ids[ann.image_id]
            annotations.append(entry)
    info = {
        "description": f"twinspect defect annotations of {root.name}, flattened",
        "format_version": FORMAT_VERSION,
        "dataset_format_version": read_format_version(root),
    }
    return {"info": info, "images": images, "annotations": annotations, "categories": tree.to_coco()}
