"""The hierarchical defect annotation format (paper §3.2): BOP poses plus COCO-style defects.

Each BOP scene holds a ``defects.json``: COCO images, annotations and categories, where structural
defects are RLE masks and logical defects polygons, each tied to an assembly part, with
unit-suffixed attributes and, for predictions, a score. Categories form an extensible tree
(:class:`CategoryTree`), extended per dataset by ``defect_categories.json``.
"""

from twinspect.annotations.categories import USER_CATEGORIES_FILE, CategoryTree, check_category_file
from twinspect.annotations.dataset import (
    ValidationReport,
    dataset_stats,
    read_format_version,
    scene_dirs,
    to_flat_coco,
    validate_dataset,
)
from twinspect.annotations.io import (
    DEFECTS_FILE,
    build_annotation,
    check_defects,
    new_defect_file,
    read_defects,
    write_defects,
    write_json_atomic,
)
from twinspect.annotations.issues import ValidationIssue
from twinspect.annotations.masks import (
    area_of_mask,
    bbox_of_mask,
    mask_to_polygons,
    mask_to_rle,
    polygons_to_mask,
    rle_to_mask,
    segmentation_to_mask,
)
from twinspect.annotations.schema import (
    FORMAT_VERSION,
    Attributes,
    Category,
    DefectAnnotation,
    DefectFile,
    ImageEntry,
    PartRef,
    RleSegmentation,
    json_schema,
)
from twinspect.annotations.validation import check_defect_data

__all__ = [
    "DEFECTS_FILE",
    "FORMAT_VERSION",
    "USER_CATEGORIES_FILE",
    "Attributes",
    "Category",
    "CategoryTree",
    "DefectAnnotation",
    "DefectFile",
    "ImageEntry",
    "PartRef",
    "RleSegmentation",
    "ValidationIssue",
    "ValidationReport",
    "area_of_mask",
    "bbox_of_mask",
    "build_annotation",
    "check_category_file",
    "check_defect_data",
    "check_defects",
    "dataset_stats",
    "json_schema",
    "mask_to_polygons",
    "mask_to_rle",
    "new_defect_file",
    "polygons_to_mask",
    "read_defects",
    "read_format_version",
    "rle_to_mask",
    "scene_dirs",
    "segmentation_to_mask",
    "to_flat_coco",
    "validate_dataset",
    "write_defects",
    "write_json_atomic",
]
