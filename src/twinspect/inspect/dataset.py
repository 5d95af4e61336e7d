"""Inspect every frame of a dataset (BOP layout with ``scenes/NNNNNN``), resumable, multi-view per scene.

The output folder holds a run manifest (:mod:`twinspect.io.manifest`): the dataset's identity, the settings
that shape the output (images on or off, multi-view, detector, renderer, model and configuration digests,
package version) and, per finished scene, the digest of its inputs and the SHA-256 of every file it wrote. A
resumed run skips exactly the scenes whose entry still matches and whose files are intact; it redoes the rest
(missing, empty, corrupt or made under other settings) and refuses an output folder of another dataset.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from twinspect.core.errors import DataFormatError
from twinspect.inspect.pipeline import Inspector

if TYPE_CHECKING:
    from twinspect.annotations import CategoryTree
    from twinspect.annotations.schema import DefectAnnotation
    from twinspect.cad.model import TwinModel

__all__ = ["inspect_dataset", "run_settings", "model_digest", "SCENE_INPUT_FILES"]

SCENE_INPUT_FILES = ("scene_camera.json", "scene_gt.json", "defects.json")
"""The files of a dataset scene whose bytes go into its input digest (with the names and sizes of its images)."""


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


def model_digest(model: TwinModel) -> str:
    """SHA-256 of a twin model's geometry, colours, parts, symmetry and don't-care regions."""
    h = hashlib.sha256()
    for arr in (model.vertices_mm, model.faces, model.vertex_colors, model.face_part):
        h.update(str(arr.dtype).encode() + str(arr.shape).encode())
        h.update(arr.tobytes())
    h.update(repr((model.name, model.symmetry_order, model.parts, model.ignore_regions)).encode())
    return h.hexdigest()


def run_settings(inspector: Inspector, images: bool, multiview: bool) -> dict[str, Any]:
    """What shapes a dataset run's output: output options, detector, renderer, model, configuration, version."""
    from twinspect import __version__
    from twinspect.io.manifest import digest, file_sha256

    detector = inspector.config.detector
    settings: dict[str, Any] = {
        "images": bool(images), "multiview": bool(multiview), "renderer": inspector.config.renderer,
        "detector": detector, "detector_class": type(inspector.detector).__name__,
        "model_sha256": model_digest(inspector.model), "config_sha256": digest(repr(inspector.config)),
        "twinspect_version": __version__,
    }
    if detector.startswith("onnx:") and Path(detector[5:]).is_file():
        settings["detector_sha256"] = file_sha256(detector[5:])
    return settings


def _inspect_scene(scene_dir: Path, out_scene: Path, inspector: Inspector, base, tree: CategoryTree, pts,
                   images: bool, multiview: bool) -> list[Path]:
    """Inspect one scene's views together; write its results, images and defects.json; return the files."""
    from twinspect.annotations import new_defect_file, write_defects
    from twinspect.core.frame import RGBDFrame
    from twinspect.evaluate.pose_metrics import add
    from twinspect.inspect.outputs import result_record, write_frame_images
    from twinspect.inspect.verdicts import verdicts_to_annotations
    from twinspect.io.atomic import write_json
    from twinspect.io.bop import image_path, read_scene_camera, read_scene_gt
    from twinspect.io.images import read_depth, read_rgb

    cams = read_scene_camera(scene_dir / "scene_camera.json", base.width, base.height)
    if not cams:
        raise DataFormatError(f"{scene_dir / 'scene_camera.json'}: lists no image; expected at least one")
    gt = read_scene_gt(scene_dir / "scene_gt.json") if (scene_dir / "scene_gt.json").is_file() else {}
    gt_labels = _ground_truth_labels(scene_dir, tree)
    ids = sorted(cams)
    loaded: dict[int, RGBDFrame] = {}

    def frames() -> Iterator[RGBDFrame]:
        """Each view read when it is its turn (and dropped after its results are written)."""
        for k in ids:
            loaded.clear()
            rgb = read_rgb(image_path(scene_dir, "rgb", k), cams[k].intrinsics)
            depth = read_depth(image_path(scene_dir, "depth", k), cams[k].depth_scale, cams[k].intrinsics)
            loaded[k] = RGBDFrame(rgb, depth, cams[k].intrinsics)
            yield loaded[k]

    w2c = [cams[k].world_to_camera if multiview else None for k in ids]
    written: list[Path] = []
    image_entries: list[dict[str, Any]] = []
    anns: list[DefectAnnotation] = []
    # one result at a time: its full-frame maps are written and dropped before the next view is inspected
    for k, res in zip(ids, inspector.iter_views(frames(), w2c), strict=True):
        frame = loaded[k]
        extra = {"scene_id": int(scene_dir.name), "im_id": k, "ground_truth": gt_labels.get(k, [])}
        if res.pose is not None and k in gt and gt[k]:
            extra["add_mm"] = float(add(res.pose, gt[k][0].pose, pts))
        written.append(write_json(out_scene / "results" / f"{k:06d}.json", result_record(res, extra)))
        image_entries.append({"id": k, "file_name": f"rgb/{k:06d}.png", "width": frame.intrinsics.width,
                              "height": frame.intrinsics.height, "scene_id": int(scene_dir.name), "im_id": k})
        anns += verdicts_to_annotations(res.verdicts, image_id=k, start_id=len(anns) + 1, model=inspector.model)
        if images:
            written += write_frame_images(res, frame, out_scene / "images", f"{k:06d}", masks=False)
        del res, frame
    loaded.clear()
    written.append(write_defects(out_scene / "defects.json", new_defect_file(image_entries, anns, tree)))
    return written


def _scene_job(ins: Inspector, job: tuple) -> list[Path]:
    """One scene on a worker (local or a Ray actor holding ``ins``)."""
    scene_dir, out_scene, base, tree, pts, images, multiview = job
    return _inspect_scene(scene_dir, out_scene, ins, base, tree, pts, images, multiview)


def _rebuild(model: TwinModel, config: Any, station: Any) -> Inspector:
    return Inspector(model, config, station=station)


def _still_to_do(scene_dirs: list[Path], manifest: Any, resume: bool) -> list[tuple[Path, str]]:
    """``(scene_dir, input digest)`` of the scenes the manifest does not record as finished (all without resume)."""
    from twinspect.io.manifest import folder_digest

    todo = []
    for scene_dir in scene_dirs:
        inputs = folder_digest(scene_dir, SCENE_INPUT_FILES, ("rgb", "depth"))
        if not (resume and manifest.is_done(scene_dir.name, inputs)):
            todo.append((scene_dir, inputs))
    return todo


def _run_scenes(todo: list[tuple[Path, str]], out: Path, inspector: Inspector, args: tuple, executor: str,
                workers: int, address: str | None, stop) -> Iterator[tuple[tuple[Path, str], list[Path]]]:
    """``((scene_dir, inputs), files)`` of every scene of ``todo`` as it is finished; none started once ``stop()``."""
    jobs = [((d, inputs), (d, out / "scenes" / d.name, *args)) for d, inputs in todo]
    if executor == "local":
        for key, job in jobs:
            if stop():
                return
            yield key, _scene_job(inspector, job)
        return
    from functools import partial

    from twinspect.distributed import run_unordered

    make = partial(_rebuild, inspector.model, inspector.config, inspector.station)
    yield from run_unordered(jobs, _scene_job, workers, make, address, stop)


def inspect_dataset(dataset: str | os.PathLike[str], out: str | os.PathLike[str], inspector: Inspector,
                    images: bool = True, resume: bool = True, multiview: bool = True, progress=None,
                    scenes: list[int] | None = None, executor: str = "local", workers: int = 1,
                    address: str | None = None) -> dict:
    """Inspect all scenes; write ``out/scenes/NNNNNN/{defects.json, results/, images/}`` and ``out/manifest.json``.

    Parameters
    ----------
    dataset, out : path
        The dataset and the output folder.
    inspector : Inspector
        Does the inspection (its model, detector, renderer and config are recorded in the manifest).
    images : bool
        Also write each frame's camera image, twin render, heatmaps and overlay.
    resume : bool
        Skip the scenes the manifest records as finished from the same inputs under the same settings, with
        intact files. Without it every selected scene is redone. Stale temp files are removed either way.
    multiview : bool
        Carry the pose from view to view through the recorded camera poses.
    progress, scenes : callable, list of int, optional
        ``progress(label, done, total)`` after every scene; only these scene ids.
    executor, workers, address
        ``local``: scene after scene with ``inspector``; ``ray``: on ``workers`` Ray actors with Inspectors like it
        (:mod:`twinspect.distributed`), at the cluster ``address`` or on a local Ray. The outputs are the same.

    Returns
    -------
    dict
        ``dataset``, ``scenes``, ``inspected``, ``skipped``, ``frames_inspected``, ``removed_temp_files``.

    Raises
    ------
    RunInterrupted
        On SIGINT / SIGTERM, after the scene in progress is written (exit code 130 in the CLI).
    OutputError
        When ``out`` cannot be written or holds the output of another dataset.
    """
    from twinspect.annotations import CategoryTree
    from twinspect.distributed import check_executor
    from twinspect.inspect.stopping import RunInterrupted, stop_requests
    from twinspect.io.atomic import prepare_output_dir, remove_stale_temp_files, write_json
    from twinspect.io.bop import read_camera_json
    from twinspect.io.manifest import RunManifest, dataset_identity

    check_executor(executor, workers)
    dataset, out = Path(dataset), Path(out)
    base, _ = read_camera_json(dataset / "camera.json")
    all_dirs = sorted(p for p in (dataset / "scenes").glob("[0-9]*") if p.is_dir())
    scene_dirs = all_dirs if scenes is None else [p for p in all_dirs if int(p.name) in set(scenes)]
    if not scene_dirs:
        raise DataFormatError(f"{dataset}: no scenes/NNNNNN folders to inspect")
    tree = CategoryTree.for_dataset(dataset)
    identity = dataset_identity(dataset, [p.name for p in all_dirs])
    prepare_output_dir(out)
    manifest = RunManifest.open(out, identity, run_settings(inspector, images, multiview), resume=resume)
    removed = remove_stale_temp_files(out)
    pts = inspector.model.sample_points(2000, seed=0)
    todo = _still_to_do(scene_dirs, manifest, resume)
    skipped, done, frames = len(scene_dirs) - len(todo), 0, 0
    if progress and skipped:  # the bar starts where the manifest left off
        progress("inspect", skipped, len(scene_dirs))
    with stop_requests() as stop:
        args = (base, tree, pts, images, multiview)
        for (scene_dir, inputs), files in _run_scenes(todo, out, inspector, args, executor, workers, address,
                                                      lambda: bool(stop)):
            manifest.record(scene_dir.name, inputs, files)
            done += 1
            frames += sum(1 for f in files if f.parent.name == "results")
            if progress:
                progress("inspect", skipped + done, len(scene_dirs))
        if stop and done < len(todo):
            raise RunInterrupted(f"stopped by {stop.signal} after {skipped + done} of {len(scene_dirs)} scenes ({done} "
                                 f"inspected now); every finished scene is saved in {out}, run the same command again")
    manifest.save()
    if executor != "local":  # a worker killed mid-write (then restarted and its scene redone) left its temp file
        removed += remove_stale_temp_files(out)
    write_json(out / "inspect_info.json", {"dataset": str(dataset), "dataset_sha256": identity["sha256"],
                                           "scenes": len(manifest.units), "manifest": "manifest.json"})
    return {"dataset": str(dataset), "scenes": len(scene_dirs), "inspected": done, "skipped": skipped,
            "frames_inspected": frames, "removed_temp_files": len(removed)}
