"""Builders of a tiny synthetic defect dataset: 2 scenes of 64x48 images, masks drawn by hand."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from twinspect.annotations import (
    ImageEntry,
    build_annotation,
    new_defect_file,
    write_defects,
)

WIDTH, HEIGHT = 64, 48


def rect_mask(y0: int, y1: int, x0: int, x1: int) -> np.ndarray:
    mask = np.zeros((HEIGHT, WIDTH), bool)
    mask[y0:y1, x0:x1] = True
    return mask


def crack_mask() -> np.ndarray:
    """A 2 px wide diagonal crack."""
    mask = np.zeros((HEIGHT, WIDTH), bool)
    for i in range(20):
        mask[5 + i, 10 + i : 12 + i] = True
    return mask


def blob_mask() -> np.ndarray:
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    cv2.circle(mask, (45, 30), 6, 1, -1)
    return mask.astype(bool)


@dataclass(frozen=True)
class Dataset:
    root: Path
    masks: dict[int, np.ndarray]  # annotation id -> source mask (scene 0)

    @property
    def scene0(self) -> Path:
        return self.root / "scenes" / "000000" / "defects.json"

    @property
    def scene1(self) -> Path:
        return self.root / "scenes" / "000001" / "defects.json"


def _image(scene_id: int, im_id: int, image_id: int) -> ImageEntry:
    return ImageEntry(
        id=image_id, file_name=f"rgb/{im_id:06d}.png", width=WIDTH, height=HEIGHT, scene_id=scene_id, im_id=im_id
    )


def _write_rgb(scene_dir: Path, im_id: int) -> None:
    path = scene_dir / "rgb" / f"{im_id:06d}.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.full((HEIGHT, WIDTH, 3), 40 + 30 * im_id, np.uint8)
    if not cv2.imwrite(str(path), image):
        raise RuntimeError(f"could not write {path}")


def make_dataset(root: Path) -> Dataset:
    """Scene 0: two images with 5 defects (2 structural, 3 logical); scene 1: one defect-free image."""
    masks = {
        1: crack_mask(),
        2: blob_mask(),
        3: rect_mask(30, 42, 5, 20),
        4: rect_mask(4, 14, 40, 56),
        5: rect_mask(20, 30, 40, 56),
    }
    anns = [
        build_annotation(masks[1], "crack", annotation_id=1, image_id=0, part=(3, "coil_03"),
                         attributes={"depth_mm": 3.0}),
        build_annotation(masks[2], "deformation", annotation_id=2, image_id=0, part=(5, "coil_05"),
                         attributes={"volume_cm3": 4.0}),
        build_annotation(masks[3], "existence", annotation_id=3, image_id=0, part=(7, "coil_07")),
        build_annotation(masks[4], "type", annotation_id=4, image_id=1, part=(1, "coil_01"),
                         attributes={"swapped_with": "coil_02"}),
        build_annotation(masks[5], "type", annotation_id=5, image_id=1, part=(2, "coil_02"),
                         attributes={"swapped_with": 1}),
    ]
    scene0 = root / "scenes" / "000000"
    scene1 = root / "scenes" / "000001"
    for im_id in (0, 1):
        _write_rgb(scene0, im_id)
    _write_rgb(scene1, 0)
    write_defects(scene0 / "defects.json", new_defect_file([_image(0, 0, 0), _image(0, 1, 1)], anns))
    write_defects(scene1 / "defects.json", new_defect_file([_image(1, 0, 0)]))
    (root / "dataset_info.json").write_text(json.dumps({"format_version": "1.0", "seed": 0}))
    return Dataset(root, masks)
