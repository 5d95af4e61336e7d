"""Pydantic models of the per-scene ``defects.json`` file (COCO-shaped, paper §3.2).

One ``defects.json`` per BOP scene holds the defects of that scene: COCO ``images``, ``annotations``
and ``categories``, extended with the assembly part a defect belongs to, unit-suffixed attributes
and, for predictions, a confidence ``score``. Structural defects carry a COCO RLE mask, logical
defects a list of polygons (see :mod:`twinspect.annotations.categories`).

These models check the shape of the data only (types, ranges, required fields). The semantic checks
that need the whole file or the category tree (unknown ids, RLE size against the image, geometry
against the category) live in :mod:`twinspect.annotations.validation`.

Coordinates follow pycocotools: pixel ``(u, v)`` covers the square ``[u, u + 1] x [v, v + 1]``, so a
polygon around a whole image runs from 0 to ``width`` (not ``width - 1``).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    PlainValidator,
    SerializerFunctionWrapHandler,
    Tag,
    WithJsonSchema,
    field_validator,
    model_serializer,
    model_validator,
)

from twinspect.core.camera import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE_PX
from twinspect.core.errors import AnnotationError

__all__ = [
    "FORMAT_VERSION",
    "Geometry",
    "Category",
    "ImageEntry",
    "PartRef",
    "Attributes",
    "RleSegmentation",
    "Polygon",
    "Segmentation",
    "DefectAnnotation",
    "DefectFile",
    "json_schema",
]

FORMAT_VERSION = "1.0"
"""Version of the defect annotation format these models describe (``major.minor``)."""

Geometry = Literal["mask", "polygon"]
"""How a category's defects are drawn: ``"mask"`` (COCO RLE) or ``"polygon"`` (COCO polygons)."""

_STRICT = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False)
MAX_ID = 2**63 - 1
"""Largest id (image, annotation, category, scene, image in a scene): COCO tools keep ids as signed 64-bit ints."""


class Category(BaseModel):
    """One node of the defect category tree, as written in a COCO ``categories`` list.

    Parameters
    ----------
    id : int
        Category id (>= 1), unique in the tree.
    name : str
        Category name, unique in the tree (e.g. ``"crack"``).
    supercategory : str
        Name of the root ancestor (a root names itself), e.g. ``"structural"``.
    parent_id : int or None
        Id of the parent node; ``None`` for a root.
    geometry : {"mask", "polygon"}
        Geometry of the defects of this category, inherited from the root.
    """

    model_config = _STRICT

    id: int = Field(ge=1, le=MAX_ID)
    name: str = Field(min_length=1)
    supercategory: str = Field(min_length=1)
    parent_id: Annotated[int, Field(ge=1, le=MAX_ID)] | None
    geometry: Geometry


class ImageEntry(BaseModel):
    """One image of a scene, as written in a COCO ``images`` list.

    Parameters
    ----------
    id : int
        Image id (>= 0), unique in the file; annotations refer to it by ``image_id``.
    file_name : str
        Path of the colour image relative to the scene folder, e.g. ``"rgb/000000.png"``.
    width, height : int
        Image size in pixels (> 0, at most 65535 each and 2^28 in all).
    scene_id : int
        BOP scene id (the number of the scene folder).
    im_id : int
        BOP image id inside the scene (the key of ``scene_gt.json``).

    Extra keys (``license``, ``date_captured``, ...) are kept as they come.
    """

    model_config = ConfigDict(strict=True, extra="allow", frozen=True, allow_inf_nan=False)

    id: int = Field(ge=0, le=MAX_ID)
    file_name: str = Field(min_length=1)
    width: int = Field(gt=0, le=MAX_IMAGE_SIDE_PX)
    height: int = Field(gt=0, le=MAX_IMAGE_SIDE_PX)
    scene_id: int = Field(ge=0, le=MAX_ID)
    im_id: int = Field(ge=0, le=MAX_ID)

    @model_validator(mode="after")
    def _pixels(self) -> ImageEntry:
        if self.width * self.height > MAX_IMAGE_PIXELS:
            raise AnnotationError(f"expected an image of at most {MAX_IMAGE_PIXELS} px, got {self.width}x"
                                  f"{self.height} = {self.width * self.height} px")
        return self


class PartRef(BaseModel):
    """The assembly part a defect belongs to.

    Parameters
    ----------
    index : int
        Index of the part in the assembly (``assembly.json``), or -1 for a defect tied to no part.
    name : str or None
        Name of the part (e.g. ``"coil_07"``); ``None`` when not tied to a part.
    """

    model_config = _STRICT

    index: int = Field(ge=-1, le=MAX_ID)
    name: str | None = Field(default=None, min_length=1)


def _check_part_key(value: Any) -> str | int:
    if isinstance(value, bool) or not isinstance(value, str | int):
        raise AnnotationError(f"expected a part name (str) or index (int), got {value!r}")
    return value


PartKey = Annotated[
    str | int,
    PlainValidator(_check_part_key),
    WithJsonSchema({"anyOf": [{"type": "string"}, {"type": "integer"}]}),
]
"""A part name (str) or index (int)."""


def _rgb_field(description: str) -> Any:
    return Field(default=None, min_length=3, max_length=3, description=description)


class Attributes(BaseModel):
    """Optional measured properties of a defect; every key is unit-suffixed.

    Parameters
    ----------
    volume_cm3 : float, optional
        Added (deformation) or missing material volume in cm^3 (> 0).
    depth_mm : float, optional
        Depth of a crack in mm (> 0).
    offset_mm : float, optional
        Displacement of a misplaced part from its nominal position in mm.
    rotation_deg : float, optional
        Rotation of a misplaced part from its nominal orientation in degrees.
    swapped_with : str or int, optional
        Name or index of the part a wrongly typed part was swapped with.
    expected_color_rgb, observed_color_rgb : list of 3 int, optional
        Colours as 8-bit RGB values (0-255).

    Other keys are allowed (user extensions) and kept as they come. Keys left unset are not written.
    """

    model_config = ConfigDict(strict=True, extra="allow", frozen=True, allow_inf_nan=False)

    volume_cm3: float | None = Field(default=None, gt=0)
    depth_mm: float | None = Field(default=None, gt=0)
    offset_mm: float | None = None
    rotation_deg: float | None = None
    swapped_with: PartKey | None = None
    expected_color_rgb: list[Annotated[int, Field(ge=0, le=255)]] | None = _rgb_field("8-bit RGB")
    observed_color_rgb: list[Annotated[int, Field(ge=0, le=255)]] | None = _rgb_field("8-bit RGB")

    @model_serializer(mode="wrap")
    def _drop_unset(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        return {key: value for key, value in handler(self).items() if value is not None}


class RleSegmentation(BaseModel):
    """A compressed COCO run-length encoding, as pycocotools ``mask.encode`` gives it.

    Parameters
    ----------
    size : list of 2 int
        ``[height, width]`` of the mask in pixels.
    counts : str
        Compressed run lengths (column-major, starting with background), as a string.
    """

    model_config = _STRICT

    size: list[Annotated[int, Field(ge=1, le=MAX_IMAGE_SIDE_PX)]] = Field(min_length=2, max_length=2)
    counts: str


def _check_polygon(coords: list[float]) -> list[float]:
    if len(coords) % 2 != 0:
        raise AnnotationError(f"expected an even number of coordinates (x, y pairs), got {len(coords)} coordinates")
    if len(coords) < 6:
        raise AnnotationError(
            f"expected at least 3 points (6 coordinates), got {len(coords) // 2} points ({len(coords)} coordinates)"
        )
    return coords


Polygon = Annotated[
    list[float],
    AfterValidator(_check_polygon),
    Field(json_schema_extra={"minItems": 6}, description="Flat x1, y1, x2, y2, ... in pixels."),
]
"""One polygon: flat ``[x1, y1, x2, y2, ...]`` in pixels, at least 3 points."""


def _segmentation_kind(value: Any) -> str | None:
    if isinstance(value, dict | RleSegmentation):
        return "rle"
    if isinstance(value, list):
        return "polygons"
    return None


Segmentation = Annotated[
    Annotated[RleSegmentation, Tag("rle")] | Annotated[list[Polygon], Tag("polygons"), Field(min_length=1)],
    Discriminator(
        _segmentation_kind,
        custom_error_type="segmentation_type",
        custom_error_message="expected an RLE object {size, counts} or a list of polygons",
    ),
]
"""A structural defect's RLE mask or a logical defect's list of polygons."""


class DefectAnnotation(BaseModel):
    """One defect (ground truth or prediction), a COCO annotation with twinspect extensions.

    Parameters
    ----------
    id : int
        Annotation id (>= 0), unique in the file.
    image_id : int
        Id of the image (in ``images``) the defect is seen in.
    category_id : int
        Id of the defect category (in ``categories``).
    segmentation : RleSegmentation or list of Polygon
        RLE for structural categories, polygons for logical ones.
    area : float
        Number of pixels of the rasterised segmentation.
    bbox : list of 4 float
        ``[x, y, w, h]`` in pixels of the rasterised segmentation (pycocotools ``toBbox``).
    iscrowd : {0, 1}
        COCO crowd flag; twinspect writes 0.
    part : PartRef
        Assembly part the defect belongs to.
    attributes : Attributes
        Unit-suffixed properties of the defect (may be empty).
    score : float, optional
        Confidence in [0, 1]; present in predictions, absent from ground truth.
    """

    model_config = _STRICT

    id: int = Field(ge=0, le=MAX_ID)
    image_id: int = Field(ge=0, le=MAX_ID)
    category_id: int = Field(ge=1, le=MAX_ID)
    segmentation: Segmentation
    area: float = Field(ge=0)
    bbox: list[float] = Field(min_length=4, max_length=4)
    iscrowd: Literal[0, 1]
    part: PartRef
    attributes: Attributes = Field(default_factory=Attributes)
    score: float | None = Field(default=None, ge=0.0, le=1.0)

    @field_validator("bbox")
    @classmethod
    def _bbox_size(cls, bbox: list[float]) -> list[float]:
        if bbox[2] < 0 or bbox[3] < 0:
            raise AnnotationError(f"expected [x, y, w, h] with w, h >= 0, got {bbox}")
        return bbox

    @model_serializer(mode="wrap")
    def _drop_missing_score(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        data = handler(self)
        if data.get("score") is None:
            data.pop("score", None)
        return data

    @property
    def is_rle(self) -> bool:
        """Whether the segmentation is an RLE mask (else a list of polygons)."""
        return isinstance(self.segmentation, RleSegmentation)


class DefectFile(BaseModel):
    """The content of one ``defects.json`` (loadable with ``pycocotools.coco.COCO``).

    Parameters
    ----------
    images : list of ImageEntry
    annotations : list of DefectAnnotation
    categories : list of Category
    info : dict, optional
        COCO ``info`` block (free form); not written when ``None``.

    Other top-level keys (e.g. COCO ``licenses``) are kept as they come.
    """

    model_config = ConfigDict(strict=True, extra="allow", frozen=True, allow_inf_nan=False)

    info: dict[str, Any] | None = None
    images: list[ImageEntry]
    annotations: list[DefectAnnotation]
    categories: list[Category]

    @model_serializer(mode="wrap")
    def _drop_missing_info(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        data = handler(self)
        if data.get("info") is None:
            data.pop("info", None)
        return data


def json_schema() -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of ``defects.json``.

    Returns
    -------
    dict
        The schema; it covers the shape of the file, not the semantic checks of
        :func:`twinspect.annotations.validation.check_defect_data` (ids that must exist, RLE size
        equal to the image size, geometry matching the category).
    """
    schema = DefectFile.model_json_schema(mode="validation")
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "twinspect defects.json",
        "description": (
            f"Per-scene defect annotations, twinspect format {FORMAT_VERSION}: COCO images, annotations "
            "and categories plus part, attributes and score. Structural defects use COCO RLE, logical "
            "defects COCO polygons."
        ),
        "x-format-version": FORMAT_VERSION,
        **{key: value for key, value in schema.items() if key not in ("title", "description")},
    }
