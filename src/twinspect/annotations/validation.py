"""Full validation of a parsed ``defects.json``: shape (pydantic) and meaning (ids, sizes, geometry).

Every problem is collected as a :class:`ValidationIssue` naming the file, the annotation id (when
there is one), the field, what was expected and what came. Nothing here touches disk.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import PurePosixPath
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from twinspect.annotations.categories import CategoryTree
from twinspect.annotations.issues import ValidationIssue
from twinspect.annotations.masks import polygons_to_mask, rle_to_mask
from twinspect.annotations.schema import Category, DefectAnnotation, DefectFile, ImageEntry, RleSegmentation
from twinspect.core.errors import AnnotationError

__all__ = ["check_defect_data", "POLYGON_SLACK_PX", "AREA_TOLERANCE_PX", "AREA_TOLERANCE_REL", "BBOX_TOLERANCE_PX"]

POLYGON_SLACK_PX = 1.0
"""Polygon coordinates may lie this far outside ``[0, W] x [0, H]`` (pixels)."""
AREA_TOLERANCE_PX = 2.0
AREA_TOLERANCE_REL = 0.05
"""A stored ``area`` may differ from the rasterised one by ``max(AREA_TOLERANCE_PX, REL * area)``."""
BBOX_TOLERANCE_PX = 2.0
"""A stored ``bbox`` value may differ from the rasterised one by this many pixels."""

_SEGMENTATION_TAGS = ("rle", "polygons")
_TOP_LISTS = ("images", "annotations", "categories")


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _loc_path(loc: tuple[Any, ...]) -> str:
    parts: list[str] = []
    previous: Any = None
    for item in loc:
        if previous == "segmentation" and item in _SEGMENTATION_TAGS:
            previous = item
            continue
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(("." if parts else "") + str(item))
        previous = item
    return "".join(parts) or "(root)"


def _error_message(err: Mapping[str, Any]) -> str:
    kind = err["type"]
    if kind == "missing":
        return "missing required field; expected it to be present, got nothing"
    if kind == "extra_forbidden":
        return f"unknown field; expected only the fields of the format, got {_short(err.get('input'))}"
    msg = str(err["msg"]).removeprefix("Value error, ")
    got = _short(err.get("input"))
    if msg.startswith("expected"):
        return msg if "got" in msg else f"{msg}, got {got}"
    if msg.startswith("Input should be "):
        return f"expected {msg.removeprefix('Input should be ')}, got {got}"
    return f"expected: {msg[:1].lower()}{msg[1:]}; got {got}"


def _validate_item(
    model: type[BaseModel], raw: Any, file: str, prefix: str, annotation_id: int | None
) -> tuple[Any, list[ValidationIssue]]:
    try:
        return model.model_validate(raw), []
    except ValidationError as exc:
        issues = []
        for err in exc.errors(include_url=False):
            path = _loc_path(tuple(err["loc"]))
            field = path if not prefix else (prefix + ("" if path.startswith("[") else ".") + path)
            if path == "(root)":
                field = prefix or path
            issues.append(ValidationIssue(file, field, _error_message(err), annotation_id))
        return None, issues


def _raw_id(raw: Any) -> int | None:
    ident = raw.get("id") if isinstance(raw, dict) else None
    return ident if isinstance(ident, int) and not isinstance(ident, bool) else None


def _check_images(
    raw_images: list[Any], file: str
) -> tuple[dict[int, ImageEntry], list[ImageEntry], list[ValidationIssue]]:
    issues: list[ValidationIssue] = []
    images: list[ImageEntry] = []
    by_id: dict[int, ImageEntry] = {}
    by_bop: dict[tuple[int, int], int] = {}
    for index, raw in enumerate(raw_images):
        where = f"images[{index}]"
        image, item_issues = _validate_item(ImageEntry, raw, file, where, None)
        issues.extend(item_issues)
        if image is None:
            continue
        images.append(image)
        if image.id in by_id:
            msg = f"duplicate image id; expected ids unique in the file, got {image.id} twice"
            issues.append(ValidationIssue(file, f"{where}.id", msg))
        by_id.setdefault(image.id, image)
        key = (image.scene_id, image.im_id)
        if key in by_bop:
            msg = (
                f"duplicate BOP image; expected each (scene_id, im_id) once, got ({key[0]}, {key[1]}) "
                f"also for image {by_bop[key]}"
            )
            issues.append(ValidationIssue(file, f"{where}.im_id", msg))
        by_bop.setdefault(key, image.id)
        name = image.file_name
        pure = PurePosixPath(name)
        if "\\" in name or pure.is_absolute() or ".." in pure.parts:
            msg = f"expected a relative path inside the scene folder using '/', got {name!r}"
            issues.append(ValidationIssue(file, f"{where}.file_name", msg))
    return by_id, images, issues


def _check_categories(
    raw_categories: list[Any], file: str, tree: CategoryTree
) -> tuple[dict[int, Category], list[Category], list[ValidationIssue]]:
    issues: list[ValidationIssue] = []
    categories: list[Category] = []
    by_id: dict[int, Category] = {}
    for index, raw in enumerate(raw_categories):
        where = f"categories[{index}]"
        cat, item_issues = _validate_item(Category, raw, file, where, None)
        issues.extend(item_issues)
        if cat is None:
            continue
        categories.append(cat)
        if cat.id in by_id:
            msg = f"duplicate category id; expected ids unique in the file, got {cat.id} twice"
            issues.append(ValidationIssue(file, f"{where}.id", msg))
            continue
        by_id[cat.id] = cat
        if cat.id not in tree:
            known = ", ".join(f"{c.id}={c.name}" for c in tree)
            msg = (
                f"category {cat.name!r} is not in the category tree; expected one of ({known}) or a node "
                f"added in defect_categories.json, got id {cat.id}"
            )
            issues.append(ValidationIssue(file, f"{where}.id", msg))
            continue
        ref = tree.get(cat.id)
        for key in ("name", "parent_id", "supercategory", "geometry"):
            if getattr(cat, key) != getattr(ref, key):
                msg = (
                    f"category {cat.id} disagrees with the category tree; expected {getattr(ref, key)!r}, "
                    f"got {getattr(cat, key)!r}"
                )
                issues.append(ValidationIssue(file, f"{where}.{key}", msg))
    return by_id, categories, issues


def _mask_of(
    ann: DefectAnnotation, image: ImageEntry, file: str
) -> tuple[np.ndarray | None, list[ValidationIssue]]:
    """Rasterise an annotation's segmentation on its image, or report why it cannot be."""
    height, width = image.height, image.width
    seg = ann.segmentation
    if isinstance(seg, RleSegmentation):
        if list(seg.size) != [height, width]:
            msg = f"expected the size [{height}, {width}] of image {image.id}, got {list(seg.size)}"
            return None, [ValidationIssue(file, "segmentation.size", msg, ann.id)]
        try:
            return rle_to_mask(seg), []
        except AnnotationError as exc:
            msg = f"expected a COCO RLE string that decodes: {exc}"
            return None, [ValidationIssue(file, "segmentation.counts", msg, ann.id)]
    issues: list[ValidationIssue] = []
    slack = POLYGON_SLACK_PX
    for index, poly in enumerate(seg):
        xs, ys = np.asarray(poly[0::2]), np.asarray(poly[1::2])
        if xs.min() < -slack or ys.min() < -slack or xs.max() > width + slack or ys.max() > height + slack:
            msg = (
                f"expected coordinates within the {width}x{height} image {image.id} (x in [{-slack:g}, "
                f"{width + slack:g}], y in [{-slack:g}, {height + slack:g}]), got x in [{xs.min():g}, "
                f"{xs.max():g}], y in [{ys.min():g}, {ys.max():g}]"
            )
            issues.append(ValidationIssue(file, f"segmentation[{index}]", msg, ann.id))
    if issues:
        return None, issues
    try:
        return polygons_to_mask(seg, height, width), []
    except AnnotationError as exc:
        return None, [ValidationIssue(file, "segmentation", f"expected polygons that rasterise: {exc}", ann.id)]


def _check_part(ann: DefectAnnotation, file: str, parts: Sequence[str]) -> list[ValidationIssue]:
    """``part`` and ``attributes.swapped_with`` against the assembly's part names (in index order)."""
    issues: list[ValidationIssue] = []
    index, name = ann.part.index, ann.part.name
    listed = ", ".join(f"{i}={n}" for i, n in enumerate(parts[:20])) + (", ..." if len(parts) > 20 else "")
    if index == -1:
        if name is not None:
            hint = f" (the assembly's part {parts.index(name)})" if name in parts else " (no part of the assembly)"
            msg = f"expected no name for index -1 (a defect tied to no part), got {name!r}{hint}"
            issues.append(ValidationIssue(file, "part.name", msg, ann.id))
    elif index >= len(parts):
        msg = f"expected a part index of the assembly (0..{len(parts) - 1}: {listed}) or -1, got {index}"
        issues.append(ValidationIssue(file, "part.index", msg, ann.id))
    elif name is not None and name != parts[index]:
        msg = f"expected the name of part {index}, {parts[index]!r}, got {name!r}"
        issues.append(ValidationIssue(file, "part.name", msg, ann.id))
    other = ann.attributes.swapped_with
    if other is not None and not (other in parts if isinstance(other, str) else 0 <= other < len(parts)):
        msg = f"expected the name or index of a part of the assembly ({listed}), got {other!r}"
        issues.append(ValidationIssue(file, "attributes.swapped_with", msg, ann.id))
    return issues


def _check_annotation(
    ann: DefectAnnotation,
    file: str,
    images: dict[int, ImageEntry],
    file_categories: dict[int, Category],
    tree: CategoryTree,
    parts: Sequence[str] | None = None,
) -> list[ValidationIssue]:
    issues: list[ValidationIssue] = [] if parts is None else _check_part(ann, file, parts)
    image = images.get(ann.image_id)
    if image is None:
        msg = f"expected the id of an image in 'images' ({sorted(images)}), got {ann.image_id}"
        issues.append(ValidationIssue(file, "image_id", msg, ann.id))
    if ann.category_id not in file_categories:
        msg = f"expected the id of a category in 'categories' ({sorted(file_categories)}), got {ann.category_id}"
        issues.append(ValidationIssue(file, "category_id", msg, ann.id))
    elif ann.category_id in tree:  # else the category entry itself is reported
        category = tree.get(ann.category_id)
        geometry = "mask" if ann.is_rle else "polygon"
        if geometry != category.geometry:
            wanted = "an RLE mask {size, counts}" if category.geometry == "mask" else "a list of polygons"
            got = "an RLE mask" if ann.is_rle else "polygons"
            msg = (
                f"category {category.name!r} is {category.supercategory} (geometry {category.geometry!r}); "
                f"expected {wanted}, got {got}"
            )
            issues.append(ValidationIssue(file, "segmentation", msg, ann.id))
    if image is None:
        return issues
    mask, mask_issues = _mask_of(ann, image, file)
    issues.extend(mask_issues)
    if mask is None:
        return issues
    area = int(np.count_nonzero(mask))
    if area == 0:
        msg = "expected a non-empty region, got a segmentation covering 0 pixels"
        issues.append(ValidationIssue(file, "segmentation", msg, ann.id))
        return issues
    if abs(ann.area - area) > max(AREA_TOLERANCE_PX, AREA_TOLERANCE_REL * area):
        msg = f"expected the pixel count of the segmentation ({area}), got {ann.area:g}"
        issues.append(ValidationIssue(file, "area", msg, ann.id))
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    bbox = [float(cols[0]), float(rows[0]), float(cols[-1] - cols[0] + 1), float(rows[-1] - rows[0] + 1)]
    if max(abs(a - b) for a, b in zip(ann.bbox, bbox, strict=True)) > BBOX_TOLERANCE_PX:
        msg = f"expected the box [x, y, w, h] of the segmentation {[f'{v:g}' for v in bbox]}, got {ann.bbox}"
        issues.append(ValidationIssue(file, "bbox", msg, ann.id))
    return issues


def check_defect_data(
    data: Any, file: str, categories: CategoryTree | None = None, parts: Sequence[str] | None = None
) -> tuple[DefectFile | None, tuple[ValidationIssue, ...]]:
    """Validate the parsed JSON of a ``defects.json`` against the format and a category tree.

    Checks the shape of every entry (pydantic), then: unique image, category and annotation ids;
    file categories that agree with the tree; ``image_id`` and ``category_id`` that exist; RLE for
    mask categories and polygons for polygon categories; RLE size equal to the image size and counts
    that decode; polygons of at least 3 points inside the image (``POLYGON_SLACK_PX`` slack);
    non-empty regions; ``area`` and ``bbox`` that match the segmentation; ``score`` in [0, 1].

    Parameters
    ----------
    data : Any
        The parsed JSON.
    file : str
        Name of the file, used in every issue.
    categories : CategoryTree, optional
        The dataset's category tree; the default tree when ``None``.
    parts : sequence of str, optional
        The assembly's part names in index order: then every ``part`` must be -1 without a name, or the index
        of a part with its name (or no name), and ``attributes.swapped_with`` a part's name or index.

    Returns
    -------
    defect_file : DefectFile or None
        The validated file, or ``None`` when there are issues.
    issues : tuple of ValidationIssue
        Every problem found, in file order.
    """
    tree = categories if categories is not None else CategoryTree.default()
    if not isinstance(data, dict):
        msg = f"expected a JSON object with {', '.join(_TOP_LISTS)}, got {type(data).__name__}"
        return None, (ValidationIssue(file, "(root)", msg),)
    issues: list[ValidationIssue] = []
    lists: dict[str, list[Any]] = {}
    for key in _TOP_LISTS:
        value = data.get(key)
        if key not in data:
            issues.append(ValidationIssue(file, key, "missing required field; expected a list, got nothing"))
        elif not isinstance(value, list):
            issues.append(ValidationIssue(file, key, f"expected a list, got {type(value).__name__}"))
        lists[key] = value if isinstance(value, list) else []
    info = data.get("info")
    if info is not None and not isinstance(info, dict):
        issues.append(ValidationIssue(file, "info", f"expected an object or null, got {type(info).__name__}"))

    images_by_id, images, image_issues = _check_images(lists["images"], file)
    cats_by_id, cats, cat_issues = _check_categories(lists["categories"], file, tree)
    issues.extend(image_issues)
    issues.extend(cat_issues)

    annotations: list[DefectAnnotation] = []
    seen: dict[int, int] = {}
    for index, raw in enumerate(lists["annotations"]):
        ident = _raw_id(raw)
        prefix = "" if ident is not None else f"annotations[{index}]"
        ann, item_issues = _validate_item(DefectAnnotation, raw, file, prefix, ident)
        issues.extend(item_issues)
        if ann is None:
            continue
        annotations.append(ann)
        if ann.id in seen:
            msg = (
                f"duplicate annotation id; expected ids unique in the file, got {ann.id} also at "
                f"annotations[{seen[ann.id]}]"
            )
            issues.append(ValidationIssue(file, "id", msg, ann.id))
        seen.setdefault(ann.id, index)
        issues.extend(_check_annotation(ann, file, images_by_id, cats_by_id, tree, parts))

    if issues:
        return None, tuple(issues)
    extras = {k: v for k, v in data.items() if k not in (*_TOP_LISTS, "info")}
    defect_file = DefectFile.model_validate(
        {**extras, "info": info, "images": images, "annotations": annotations, "categories": cats}
    )
    return defect_file, ()
