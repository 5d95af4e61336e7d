"""Reading, writing and building ``defects.json`` files.

Files are only written through :func:`write_json_atomic` (a temporary file in the target folder,
then ``os.replace``), so a crash never leaves a half-written annotation file behind.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from twinspect.annotations.categories import CategoryTree
from twinspect.annotations.issues import ValidationIssue, raise_if_issues
from twinspect.annotations.masks import (
    area_of_mask,
    bbox_of_mask,
    mask_to_polygons,
    mask_to_rle,
    segmentation_to_mask,
)
from twinspect.annotations.schema import Attributes, DefectAnnotation, DefectFile, ImageEntry, PartRef
from twinspect.annotations.validation import check_defect_data
from twinspect.core.errors import AnnotationError

__all__ = [
    "DEFECTS_FILE",
    "check_defects",
    "read_defects",
    "write_defects",
    "build_annotation",
    "new_defect_file",
    "write_json_atomic",
    "dumps_coco",
]

DEFECTS_FILE = "defects.json"
"""Name of the per-scene defect annotation file."""

PartLike = PartRef | Mapping[str, Any] | tuple[int, str | None] | None


def dumps_coco(data: Mapping[str, Any]) -> str:
    """Serialise a COCO-shaped dict with one list item per line (readable, diff-friendly).

    Parameters
    ----------
    data : mapping
        JSON-ready data; top-level lists are written one item per line.

    Returns
    -------
    str
        JSON text ending in a newline.
    """
    lines = ["{"]
    items = list(data.items())
    for index, (key, value) in enumerate(items):
        comma = "," if index < len(items) - 1 else ""
        head = f"  {json.dumps(key)}: "
        if isinstance(value, list) and value:
            body = ",\n".join("    " + json.dumps(item, allow_nan=False) for item in value)
            lines.append(f"{head}[\n{body}\n  ]{comma}")
        else:
            lines.append(f"{head}{json.dumps(value, allow_nan=False)}{comma}")
    lines.append("}")
    return "\n".join(lines) + "\n"


def write_json_atomic(path: str | os.PathLike[str], data: Any, *, coco_layout: bool = False) -> Path:
    """Write JSON to ``path`` atomically: a temporary file beside it, then ``os.replace``.

    Parameters
    ----------
    path : path
        Target file; missing parent folders are created.
    data : Any
        JSON-ready data (no NaN or infinity).
    coco_layout : bool
        Write top-level lists one item per line (:func:`dumps_coco`) instead of indenting everything.

    Returns
    -------
    Path
        The written path.
    """
    from twinspect.io.atomic import atomic_write_text

    text = dumps_coco(data) if coco_layout else json.dumps(data, indent=2, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


def check_defects(
    path: str | os.PathLike[str], categories: CategoryTree | None = None, parts: Sequence[str] | None = None
) -> tuple[DefectFile | None, tuple[ValidationIssue, ...]]:
    """Read and validate a ``defects.json``, collecting every problem instead of raising.

    Parameters
    ----------
    path : path
        The file.
    categories : CategoryTree, optional
        The dataset's category tree; the default tree when ``None``.
    parts : sequence of str, optional
        The assembly's part names in index order, to check each annotation's ``part`` against.

    Returns
    -------
    defect_file : DefectFile or None
        The file, or ``None`` when there are issues.
    issues : tuple of ValidationIssue
        See :func:`twinspect.annotations.validation.check_defect_data` for what is checked. A file that cannot
        be read as JSON (missing, empty, not UTF-8, malformed, too large or nested too deep) is one issue.
    """
    from twinspect.io.jsonio import load_json

    file = str(path)
    if not Path(path).is_file():
        return None, (ValidationIssue(file, "(file)", "expected a defects JSON file, got no such file"),)
    try:
        data = load_json(path, error=AnnotationError, what="defects file")
    except AnnotationError as exc:
        problem = str(exc).removeprefix(f"{file}: ")
        return None, (ValidationIssue(file, "(file)", f"expected a readable JSON file, got: {problem}"),)
    return check_defect_data(data, file, categories, parts)


def read_defects(
    path: str | os.PathLike[str], categories: CategoryTree | None = None, parts: Sequence[str] | None = None
) -> DefectFile:
    """Read a ``defects.json`` and validate it fully.

    Parameters
    ----------
    path : path
        The file.
    categories : CategoryTree, optional
        The dataset's category tree (:meth:`CategoryTree.for_dataset`); the default tree when ``None``.
    parts : sequence of str, optional
        The assembly's part names in index order, to check each annotation's ``part`` against.

    Returns
    -------
    DefectFile

    Raises
    ------
    AnnotationError
        Listing every problem, one per line, each naming the file, the annotation id and the field.
    """
    defect_file, issues = check_defects(path, categories, parts)
    raise_if_issues(issues)
    return defect_file  # type: ignore[return-value]


def write_defects(
    path: str | os.PathLike[str], defect_file: DefectFile, categories: CategoryTree | None = None
) -> Path:
    """Validate ``defect_file`` as :func:`read_defects` would, then write it atomically.

    Parameters
    ----------
    path : path
        Target ``defects.json``; missing parent folders are created.
    defect_file : DefectFile
        The content.
    categories : CategoryTree, optional
        The dataset's category tree; the default tree when ``None``.

    Returns
    -------
    Path
        The written path.

    Raises
    ------
    AnnotationError
        When the content would not validate (nothing is written).
    """
    if not isinstance(defect_file, DefectFile):
        raise AnnotationError(f"{path}: expected a DefectFile to write, got {type(defect_file).__name__}")
    data = defect_file.model_dump(mode="json")
    _, issues = check_defect_data(data, str(path), categories)
    raise_if_issues(issues)
    return write_json_atomic(path, data, coco_layout=True)


def _part_ref(part: PartLike) -> PartRef:
    if part is None:
        return PartRef(index=-1, name=None)
    if isinstance(part, PartRef):
        return part
    if isinstance(part, tuple):
        if len(part) != 2:
            raise AnnotationError(f"part: expected (index, name), got {part!r}")
        return PartRef(index=int(part[0]), name=part[1])
    return PartRef.model_validate(dict(part))


def _segmentation(arr: np.ndarray, geometry: str, annotation_id: int, min_area_px: float) -> Any:
    """The mask as COCO RLE (``geometry == "mask"``) or as its outline polygons; raises on an empty result."""
    if area_of_mask(arr) == 0:
        raise AnnotationError(f"annotation {annotation_id}: mask: expected a non-empty mask, got 0 pixels")
    if geometry == "mask":
        return mask_to_rle(arr)
    polygons = mask_to_polygons(arr, min_area_px=min_area_px)
    if not polygons:
        raise AnnotationError(
            f"annotation {annotation_id}: segmentation: expected at least one polygon of >= {min_area_px:g} "
            f"px from the mask of {area_of_mask(arr)} px, got none"
        )
    return polygons


def build_annotation(
    mask: np.ndarray,
    category: int | str,
    *,
    annotation_id: int,
    image_id: int,
    part: PartLike = None,
    attributes: Attributes | Mapping[str, Any] | None = None,
    score: float | None = None,
    categories: CategoryTree | None = None,
    min_area_px: float = 1.0,
) -> DefectAnnotation:
    """Build a defect annotation from a mask, in the geometry its category asks for.

    Structural (mask) categories get the mask as COCO RLE; logical (polygon) categories get the
    outlines of the mask (:func:`mask_to_polygons`). ``area`` and ``bbox`` are computed from the
    stored segmentation (rasterised), so they match what validation recomputes.

    Parameters
    ----------
    mask : (H, W) bool
        Defect region in the image (H, W must be the image size).
    category : int or str
        Category id or name, e.g. ``"crack"``.
    annotation_id, image_id : int
        Id of the new annotation and of its image.
    part : PartRef, mapping, (index, name) or None
        Assembly part of the defect; ``None`` for a defect tied to no part (index -1).
    attributes : Attributes or mapping, optional
        Unit-suffixed attributes, e.g. ``{"depth_mm": 3.0}``.
    score : float, optional
        Confidence in [0, 1] for predictions; leave ``None`` for ground truth.
    categories : CategoryTree, optional
        Tree to resolve ``category``; the default tree when ``None``.
    min_area_px : float
        Polygon regions smaller than this are dropped (logical categories only).

    Returns
    -------
    DefectAnnotation

    Raises
    ------
    AnnotationError
        On an unknown category, an empty mask, or a mask with no region left as a polygon.
    """
    tree = categories if categories is not None else CategoryTree.default()
    cat = tree.get(category)
    arr = np.asarray(mask)
    if arr.ndim != 2:
        raise AnnotationError(f"annotation {annotation_id}: mask: expected shape (H, W), got {arr.shape}")
    height, width = arr.shape
    segmentation = _segmentation(arr, cat.geometry, annotation_id, min_area_px)
    drawn = segmentation_to_mask(segmentation, height, width)
    if isinstance(attributes, Attributes):
        attrs = attributes
    else:
        attrs = Attributes.model_validate(dict(attributes or {}))
    return DefectAnnotation(
        id=annotation_id,
        image_id=image_id,
        category_id=cat.id,
        segmentation=segmentation,
        area=float(area_of_mask(drawn)),
        bbox=bbox_of_mask(drawn),
        iscrowd=0,
        part=_part_ref(part),
        attributes=attrs,
        score=score,
    )


def new_defect_file(
    images: Sequence[ImageEntry | Mapping[str, Any]],
    annotations: list[DefectAnnotation] | None = None,
    categories: CategoryTree | None = None,
    info: Mapping[str, Any] | None = None,
) -> DefectFile:
    """Assemble a :class:`DefectFile` whose ``categories`` are the whole tree.

    Parameters
    ----------
    images : list of ImageEntry or mapping
        The images of the scene.
    annotations : list of DefectAnnotation, optional
        The defects (none for a defect-free scene).
    categories : CategoryTree, optional
        The dataset's category tree; the default tree when ``None``.
    info : mapping, optional
        COCO ``info`` block.

    Returns
    -------
    DefectFile
    """
    tree = categories if categories is not None else CategoryTree.default()
    return DefectFile(
        info=dict(info) if info is not None else None,
        images=[img if isinstance(img, ImageEntry) else ImageEntry.model_validate(dict(img)) for img in images],
        annotations=list(annotations or []),
        categories=list(tree.categories),
    )
