"""``twinspect inspect``: one frame, or every frame of a dataset (resumable)."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import cast

import typer
from rich.markup import escape

from twinspect.cli.common import console, fail, print_json, printable, progress_bar


def _ignore_boxes(specs: list[str] | None):
    """``--ignore-box x0,y0,z0,x1,y1,z1`` (model frame, mm) into IgnoreBox objects."""
    from twinspect.cad import IgnoreBox

    boxes = []
    for spec in specs or []:
        try:
            v = [float(x) for x in spec.split(",")]
        except ValueError:
            v = []
        if len(v) != 6:
            fail(f"--ignore-box {spec!r}: expected 6 comma-separated numbers x0,y0,z0,x1,y1,z1 (model frame, mm)")
        lo, hi = cast("tuple[float, float, float]", tuple(v[:3])), cast("tuple[float, float, float]", tuple(v[3:]))
        boxes.append(IgnoreBox(lo, hi, f"--ignore-box {spec}"))
    return boxes


def build_inspector(model_path: Path, mesh_unit: str | None, detector: str, renderer: str, ignore=None,
                    method: str = "twinspect", station: Path | None = None, window_max_pixels: int | None = None):
    from twinspect.cad import load_model
    from twinspect.inspect import InspectConfig, Inspector

    model = load_model(model_path, unit=mesh_unit)
    if ignore:
        model = model.with_ignore_regions(model.ignore_regions + tuple(ignore))
    if method not in ("twinspect", "paper"):
        fail(f"--method must be twinspect or paper, got {method!r}")
    taught = None
    if station is not None:
        from twinspect.inspect.station import read_station

        taught = read_station(station)
    cfg = InspectConfig(renderer=renderer, detector=detector, method=method)
    if window_max_pixels is not None:
        if window_max_pixels < 0:
            fail(f"--window-max-pixels must be >= 0 (0: judge every pixel), got {window_max_pixels}")
        cfg = replace(cfg, window_max_pixels=window_max_pixels)
    return Inspector(model, cfg, station=taught)


def inspect(
    model: Path | None = typer.Option(None, help="assembly.json or a mesh file (with --mesh-unit)."),
    camera: Path | None = typer.Option(None, help="BOP camera.json (intrinsics; depth_scale if present)."),
    rgb: Path | None = typer.Option(None, help="Colour image."),
    depth: Path | None = typer.Option(None, help="16-bit depth image."),
    depth_scale: float | None = typer.Option(None, help="mm per depth unit (overrides camera.json)."),
    pose: Path | None = typer.Option(None, help="External initial pose (JSON: R, t_mm; or BOP scene_gt)."),
    dataset: Path | None = typer.Option(None, help="Inspect every frame of this dataset instead."),
    out: Path = typer.Option(..., help="Output folder."),
    mesh_unit: str | None = typer.Option(None, help="Unit of a mesh file given as --model (mm, cm, m, inch)."),
    detector: str = typer.Option("auto", help="auto (training-free: plane, then clutter), plane, clutter or "
                                 "onnx:PATH."),
    renderer: str = typer.Option("moderngl", help="moderngl, pyrender or open3d."),
    method: str = typer.Option("twinspect", help="twinspect (this package's verdicts) or paper (the paper's "
                                                 "fixed-threshold disparity images, a baseline)."),
    station: Path | None = typer.Option(None, help="A station file from 'twinspect calibrate' (teach-in)."),
    images: bool = typer.Option(True, help="Write heatmaps and overlays (dataset mode)."),
    resume: bool = typer.Option(True, help="Skip the scenes the run manifest records as finished from the same "
                                           "inputs under the same settings, with intact files (dataset mode)."),
    executor: str = typer.Option("local", help="Dataset mode: local (scenes one after the other) or ray (scenes on "
                                               "Ray workers: the distributed extra)."),
    workers: int = typer.Option(1, min=1, help="Dataset mode with --executor ray: worker processes (CPUs)."),
    ray_address: str | None = typer.Option(None, help="Ray cluster address for --executor ray (default: "
                                                      "RAY_ADDRESS, else a local Ray instance for the run)."),
    window_max_pixels: int | None = typer.Option(
        None, help="Refine and judge a part's window of more pixels than this on a coarser grid, masks at full "
                   "resolution (default 320000, about VGA: a 2 MP view on every second pixel; at least 100000; 0: "
                   "every pixel, the finest cracks at 3-4x the time)."),
    ignore_box: list[str] = typer.Option(None, help="Don't-care box x0,y0,z0,x1,y1,z1 in the model frame, mm "
                                                     "(repeatable; adds to the assembly's ignore_regions)."),
    json_out: bool = typer.Option(False, "--json"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Inspect one RGB-D frame (--rgb/--depth/--camera/--model) or a whole dataset (--dataset)."""
    if dataset is not None:
        _inspect_dataset(dataset, out, model, mesh_unit, detector, renderer, images, resume, ignore_box, json_out,
                         quiet, method, station, executor, workers, ray_address, window_max_pixels)
        return
    missing = [n for n, v in (("--model", model), ("--camera", camera), ("--rgb", rgb), ("--depth", depth))
               if v is None]
    if missing:
        fail(f"give {', '.join(missing)} (or --dataset DIR)")
    assert model is not None and camera is not None and rgb is not None and depth is not None  # fail() raised
    for name, p in (("--model", model), ("--camera", camera), ("--rgb", rgb), ("--depth", depth)):
        if not p.is_file():
            fail(f"{name} {p}: file not found")
    from twinspect.core.frame import RGBDFrame
    from twinspect.io.atomic import prepare_output_dir, remove_stale_temp_files
    from twinspect.io.bop import read_camera_json
    from twinspect.io.images import read_depth, read_rgb

    prepare_output_dir(out)
    remove_stale_temp_files(out)

    intr, file_scale = read_camera_json(camera)
    scale = depth_scale if depth_scale is not None else file_scale
    if scale is None:
        fail(f"unknown depth scale: {camera} has no depth_scale; pass --depth-scale (mm per depth unit)")
    frame = RGBDFrame(read_rgb(rgb, intr), read_depth(depth, scale, intr), intr)
    initial = None
    if pose is not None:
        from twinspect.pose import read_pose_file

        poses = read_pose_file(pose)
        if not poses:
            fail(f"--pose {pose}: holds no pose; expected {{'R': [9 values], 't_mm': [3 values]}}, a list of "
                 "them, or BOP scene_gt entries")
        initial = poses[0]
    ins = build_inspector(model, mesh_unit, detector, renderer, _ignore_boxes(ignore_box), method, station,
                          window_max_pixels)
    res = ins.inspect(frame, initial_pose=initial, pose_source="external")
    record = _write_frame_outputs(res, frame, ins.model, rgb, depth, out)
    if json_out:
        print_json(record)
    elif not quiet:
        _print_verdicts(res, out)


def _inspect_dataset(dataset: Path, out: Path, model: Path | None, mesh_unit: str | None, detector: str,
                     renderer: str, images: bool, resume: bool, ignore_box: list[str] | None, json_out: bool,
                     quiet: bool, method: str = "twinspect", station: Path | None = None, executor: str = "local",
                     workers: int = 1, ray_address: str | None = None,
                     window_max_pixels: int | None = None) -> None:
    from twinspect.distributed import EXECUTORS
    from twinspect.inspect.dataset import inspect_dataset
    from twinspect.io.atomic import prepare_output_dir

    if not dataset.is_dir():
        fail(f"--dataset {dataset}: no such folder")
    if executor not in EXECUTORS:
        fail(f"--executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    prepare_output_dir(out)
    ins = build_inspector(model or dataset / "models" / "assembly.json", mesh_unit, detector, renderer,
                          _ignore_boxes(ignore_box), method, station, window_max_pixels)
    with progress_bar(quiet or json_out) as update:
        info = inspect_dataset(dataset, out, ins, images=images, resume=resume, progress=update, executor=executor,
                               workers=workers, address=ray_address)
    if json_out:
        print_json(info)
    elif not quiet:
        console.print(f"inspected {info['inspected']} scenes ({info['skipped']} already done) into "
                      f"[bold]{escape(printable(str(out)))}[/]")


def _write_frame_outputs(res, frame, model, rgb: Path, depth: Path, out: Path) -> dict:
    """``result.json``, ``defects.json`` and the images of a single-frame inspection; returns the record."""
    from twinspect.annotations import new_defect_file, write_defects
    from twinspect.inspect.outputs import result_record, write_frame_images
    from twinspect.inspect.verdicts import verdicts_to_annotations
    from twinspect.io.atomic import write_json

    record = result_record(res, {"rgb": str(rgb), "depth": str(depth)})
    write_frame_images(res, frame, out, "frame")
    write_json(out / "result.json", record)
    intr = frame.intrinsics
    name = os.fsencode(rgb.name).decode("utf-8", "replace")  # a name with undecodable bytes gets U+FFFD
    img = {"id": 0, "file_name": name, "width": intr.width, "height": intr.height, "scene_id": 0, "im_id": 0}
    write_defects(out / "defects.json", new_defect_file([img], verdicts_to_annotations(res.verdicts, 0, 1, model)))
    return record


def _print_verdicts(res, out: Path) -> None:
    from rich.table import Table

    t = Table(title=f"pose {res.pose_status} ({res.pose_source}) {res.reason}")
    for c in ("part", "type", "verdict", "score"):
        t.add_column(c)
    for v in res.verdicts:
        style = "green" if v.verdict == "ok" else ("dim" if v.verdict == "unknown" else "bold red")
        t.add_row(v.part_name, v.part_type, f"[{style}]{v.verdict}[/]", f"{v.score:.2f}")
    console.print(t)
    console.print(f"results in [bold]{escape(printable(str(out)))}[/] ({res.timings_ms['total']:.0f} ms)")
