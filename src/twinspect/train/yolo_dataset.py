"""Writes domain-randomised renders as an ultralytics YOLO detection dataset.

Layout::

    DIR/data.yaml                      path, train, val, names
    DIR/images/{train,val}/NNNNNN.png  long side resized to ``imgsz`` (area interpolation)
    DIR/labels/{train,val}/NNNNNN.txt  one line ``class cx cy w h`` (normalised to [0, 1]) per labelled model
    DIR/dataset.json                   generator parameters, counts, render time

Label coordinates are pixel-edge boxes divided by the image size, so they do not change with the resize.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.core.errors import TwinspectError
from twinspect.io.atomic import atomic_write_text, write_json
from twinspect.io.images import write_rgb
from twinspect.train.randomize import DomainRandomizer, RandomizationConfig

__all__ = ["YoloDataset", "write_yolo_dataset", "yolo_label_line", "read_yolo_labels", "class_names"]


@dataclass(frozen=True)
class YoloDataset:
    """A written dataset: its folder, ``data.yaml``, counts and the wall time of rendering (s)."""

    root: Path
    data_yaml: Path
    n_train: int
    n_val: int
    n_boxes: int
    render_s: float


def yolo_label_line(box_xyxy, width: int, height: int, class_id: int = 0) -> str:
    """``"class cx cy w h"`` of a pixel-edge box ``(x0, y0, x1, y1)`` in a ``width x height`` image, normalised."""
    x0, y0, x1, y1 = (float(v) for v in box_xyxy)
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise TwinspectError(f"box {box_xyxy} must lie inside the {width}x{height} image with x1 > x0, y1 > y0")
    cx, cy = (x0 + x1) / 2 / width, (y0 + y1) / 2 / height
    return f"{class_id} {cx:.6f} {cy:.6f} {(x1 - x0) / width:.6f} {(y1 - y0) / height:.6f}"


def read_yolo_labels(path: str | os.PathLike[str], width: int, height: int) -> np.ndarray:
    """(n, 5) float64 ``class, x0, y0, x1, y1`` (pixels) of a YOLO label file for a ``width x height`` image."""
    rows = []
    for line in Path(path).read_text().split("\n"):
        if not line.strip():
            continue
        c, cx, cy, bw, bh = (float(v) for v in line.split())
        rows.append([c, (cx - bw / 2) * width, (cy - bh / 2) * height, (cx + bw / 2) * width, (cy + bh / 2) * height])
    return np.asarray(rows, np.float64).reshape(-1, 5)


def class_names(models: Sequence[TwinModel], given: str | Sequence[str] | None = None) -> list[str]:
    """One class label per model: ``given`` (a string for one model) or the models' names; they must differ."""
    if given is None:
        names = [m.name for m in models]
    else:
        names = [given] if isinstance(given, str) else [str(n) for n in given]
    if len(names) != len(models):
        raise TwinspectError(f"{len(models)} models need {len(models)} class names, got {len(names)}: {names}")
    if len(set(names)) != len(names) or not all(names):
        raise TwinspectError(f"class names must be distinct and non-empty (name the models apart), got {names}")
    return names


def _resize_long_side(rgb: np.ndarray, long_side: int) -> np.ndarray:
    h, w = rgb.shape[:2]
    r = long_side / max(h, w)
    if r >= 1:
        return rgb
    size = (max(round(w * r), 1), max(round(h * r), 1))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def _clear(root: Path) -> None:
    """Empty a previous dataset written here (so no stale image survives); refuse a foreign non-empty folder."""
    if not root.exists() or not any(root.iterdir()):
        return
    if not (root / "dataset.json").is_file():
        raise TwinspectError(f"{root}: exists, is not empty and holds no dataset.json; choose a new output folder")
    for sub in ("images", "labels"):
        if (root / sub).is_dir():
            shutil.rmtree(root / sub)


def _render_range(root: Path, model: TwinModel | list[TwinModel], cfg: RandomizationConfig, indices: list[int],
                  n_train: int, imgsz: int, seed: int, backend: str, progress=None) -> int:
    """Render and write images ``indices``; return how many carry a box."""
    n_boxes = 0
    with DomainRandomizer(model, cfg, backend=backend, seed=seed) as dr:
        for done, i in enumerate(indices, 1):
            split = "train" if i < n_train else "val"
            sample = dr.sample(np.random.default_rng([seed, i]))
            h, w = sample.rgb.shape[:2]
            write_rgb(root / "images" / split / f"{i:06d}.png", _resize_long_side(sample.rgb, imgsz))
            lines = "".join(yolo_label_line(o.box_xyxy, w, h, o.class_id) + "\n" for o in sample.objects)
            n_boxes += len(sample.objects)
            atomic_write_text(root / "labels" / split / f"{i:06d}.txt", lines)
            if progress:
                progress(done)
    return n_boxes


def _render_job(args) -> int:
    return _render_range(*args)


def write_yolo_dataset(
    out_dir: str | os.PathLike[str],
    model: TwinModel | Sequence[TwinModel],
    n_images: int,
    imgsz: int,
    seed: int = 0,
    config: RandomizationConfig | None = None,
    val_fraction: float = 0.05,
    class_name: str | Sequence[str] | None = None,
    backend: str = "moderngl",
    workers: int = 1,
    progress=None,
) -> YoloDataset:
    """Render ``n_images`` randomised images of ``model`` and write them as a YOLO dataset in ``out_dir``.

    Several models make one class each (class id = position), shown together (see
    :class:`~twinspect.train.randomize.DomainRandomizer`).

    Image ``i`` draws from ``numpy.random.default_rng([seed, i])``: the dataset is the same whatever ``workers``,
    and any image can be reproduced alone. The last ``round(val_fraction * n_images)`` images (at least one
    when ``n_images >= 2``) form the val split.

    Parameters
    ----------
    class_name : str or sequence of str, optional
        Class label per model (default: the models' names, which must then differ).
    imgsz : int
        Images are stored with their long side at most this (the training size), pixels.
    workers : int
        Render processes (spawned; each opens its own GL contexts). 1 renders in this process.
    progress : callable, optional
        ``progress(label, done, total)``.
    """
    if n_images < 1:
        raise TwinspectError(f"n_images must be >= 1, got {n_images}")
    if not 0 <= val_fraction < 1:
        raise TwinspectError(f"val_fraction must be in [0, 1), got {val_fraction}")
    cfg = config if config is not None else RandomizationConfig()
    root = Path(out_dir).resolve()
    n_val = min(max(round(val_fraction * n_images), 1 if n_images >= 2 else 0), n_images - 1)
    n_train = n_images - n_val
    models = [model] if isinstance(model, TwinModel) else list(model)
    names = class_names(models, class_name)
    _clear(root)
    t0 = time.perf_counter()
    if workers <= 1:
        def tick(done: int) -> None:
            if progress:
                progress("render", done, n_images)

        n_boxes = _render_range(root, models, cfg, list(range(n_images)), n_train, imgsz, seed, backend, tick)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        step = max(1, min(50, -(-n_images // (4 * workers))))
        chunks = [list(range(i, min(i + step, n_images))) for i in range(0, n_images, step)]
        n_boxes, done = 0, 0
        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(_render_job, (root, models, cfg, c, n_train, imgsz, seed, backend)): len(c)
                    for c in chunks}
            for fut in as_completed(futs):
                n_boxes += fut.result()
                done += futs[fut]
                if progress:
                    progress("render", done, n_images)
    render_s = time.perf_counter() - t0
    yaml = (
        "# YOLO detection dataset written by twinspect train-detector (synthetic, domain-randomised)\n"
        f"path: {json.dumps(str(root))}\n"
        "train: images/train\n"
        f"val: images/{'val' if n_val else 'train'}\n"
        "names:\n" + "".join(f"  {k}: {json.dumps(n)}\n" for k, n in enumerate(names))
    )
    data_yaml = atomic_write_text(root / "data.yaml", yaml)
    write_json(root / "dataset.json", {
        "model": models[0].name if len(models) == 1 else [m.name for m in models], "class_names": names,
        "n_images": n_images, "n_train": n_train, "n_val": n_val, "n_boxes": n_boxes, "imgsz": imgsz, "seed": seed,
        "render_s": round(render_s, 2),
        "randomization": asdict(cfg),
    })
    return YoloDataset(root, data_yaml, n_train, n_val, n_boxes, render_s)
