"""Inspect every frame of a dataset (BOP layout with ``scenes/NNNNNN``), resumable, multi-view per scene."""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

from twinspect.core.errors import DataFormatError
from twinspect.inspect.pipeline import Inspector

if TYPE_CHECKING:
    from twinspect.annotations.schema import DefectAnnotation

__all__ = ["inspect_dataset", "scene_done"]


def scene_done(out_scene: Path, n_images: int) -> bool:
    return (out_scene / "defects.json").is_file() and len(list((out_scene / "results").glob("*.json"))) == n_images


def _ground_truth_labels(scene_dir: Path, tree) -> dict[int, list[str]]:
    from twinspect.annotations import read_defects

    path = scene_dir / "defects.json"
    if not path.is_file():
        return {}
    gt = read_defects(path, tree)
    out: dict[int, list[str]] = {}
    for a in gt.annotations:
        out.setdefault(a.image_id, []).append(f"{a.part.name}: {tree.get(a.category_id).name}")
    return out


def inspect_dataset(dataset: str | os.PathLike[str], out: str | os.PathLike[str], inspector: Inspector,
                    images: bool = True, resume: bool = True, multiview: bool = True, progress=None,
                    scenes: list[int] | None = None) -> dict:
    """Inspect all scenes; write ``out/scenes/NNNNNN/{defects.json, results/, images/}``.

    With ``resume`` a scene whose outputs are complete is skipped, so an interrupted run continues where it
    stopped (every file is written atomically). Returns counts.
    """
    from twinspect.annotations import CategoryTree, new_defect_file, write_defects
    from twinspect.evaluate.pose_metrics import add
    from twinspect.inspect.outputs import result_record, write_frame_images
    from twinspect.inspect.verdicts import verdicts_to_annotations
    from twinspect.io.atomic import write_json
    from twinspect.io.bop import image_path, read_camera_json, read_scene_camera, read_scene_gt
    from twinspect.io.images import read_depth, read_rgb

    dataset, out = Path(dataset), Path(out)
    camera_json = dataset / "camera.json"
    base, _ = read_camera_json(camera_json)
    scene_dirs = sorted(p for p in (dataset / "scenes").glob("[0-9]*") if p.is_dir())
    if scenes is not None:
        scene_dirs = [p for p in scene_dirs if int(p.name) in set(scenes)]
    if not scene_dirs:
        raise DataFormatError(f"{dataset}: no scenes/NNNNNN folders to inspect")
    tree = CategoryTree.for_dataset(dataset)
    pts = inspector.model.sample_points(2000, seed=0)
    done = skipped = 0
    from twinspect.core.frame import RGBDFrame

    for n, scene_dir in enumerate(scene_dirs):
        cams = read_scene_camera(scene_dir / "scene_camera.json", base.width, base.height)
        out_scene = out / "scenes" / scene_dir.name
        if resume and scene_done(out_scene, len(cams)):
            skipped += 1
            if progress:
                progress("inspect", n + 1, len(scene_dirs))
            continue
        gt = read_scene_gt(scene_dir / "scene_gt.json") if (scene_dir / "scene_gt.json").is_file() else {}
        gt_labels = _ground_truth_labels(scene_dir, tree)
        ids = sorted(cams)
        frames = []
        for k in ids:
            rgb = read_rgb(image_path(scene_dir, "rgb", k), cams[k].intrinsics)
            depth = read_depth(image_path(scene_dir, "depth", k), cams[k].depth_scale, cams[k].intrinsics)
            frames.append(RGBDFrame(rgb, depth, cams[k].intrinsics))
        w2c = [cams[k].world_to_camera if multiview else None for k in ids]
        results = inspector.inspect_views(frames, w2c)
        image_entries: list[dict[str, Any]] = []
        anns: list[DefectAnnotation] = []
        for k, frame, res in zip(ids, frames, results, strict=True):
            extra = {"scene_id": int(scene_dir.name), "im_id": k, "ground_truth": gt_labels.get(k, [])}
            if res.pose is not None and k in gt and gt[k]:
                extra["add_mm"] = float(add(res.pose, gt[k][0].pose, pts))
            write_json(out_scene / "results" / f"{k:06d}.json", result_record(res, extra))
            image_entries.append({"id": k, "file_name": f"rgb/{k:06d}.png", "width": frame.intrinsics.width,
                                  "height": frame.intrinsics.height, "scene_id": int(scene_dir.name), "im_id": k})
            anns += verdicts_to_annotations(res.verdicts, image_id=k, start_id=len(anns) + 1, model=inspector.model)
            if images:
                write_frame_images(res, frame, out_scene / "images", f"{k:06d}", masks=False)
        write_defects(out_scene / "defects.json", new_defect_file(image_entries, anns, tree))
        done += 1
        if progress:
            progress("inspect", n + 1, len(scene_dirs))
    info = {"dataset": str(dataset), "scenes": len(scene_dirs), "inspected": done, "skipped": skipped}
    write_json(out / "inspect_info.json", info)
    return info
