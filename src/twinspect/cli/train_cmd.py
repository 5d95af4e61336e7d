"""``twinspect train-detector`` and ``twinspect bench detect``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from twinspect.cli.common import console, fail, print_json, progress_bar


def train_detector(
    model: list[Path] = typer.Option(..., help="assembly.json or a mesh file (with --mesh-unit) of the object; "
                                          "repeat it for one detector of several objects (a class each)."),
    out: Path = typer.Option(..., help="Output folder: detector.onnx, detector.json, dataset/, runs/."),
    images: int = typer.Option(1000, min=2, help="Synthetic images to render (5 % held out for validation)."),
    epochs: int = typer.Option(10, min=1, help="Training epochs."),
    imgsz: int = typer.Option(320, min=32, help="Network input size in pixels (multiple of 32)."),
    seed: int = typer.Option(0, help="Seed of the renders and of training."),
    batch: int = typer.Option(16, min=1, help="Batch size."),
    architecture: str = typer.Option("yolov8n.yaml", help="ultralytics model YAML, trained from scratch."),
    init: Path | None = typer.Option(None, help="Start from an earlier run's weights (OUT/runs/train/weights/best.pt) "
                                               "instead of from scratch: train longer or on new images."),
    workers: int = typer.Option(2, min=0, help="Dataloader worker processes."),
    render_workers: int = typer.Option(2, min=1, help="Processes rendering the synthetic images."),
    device: str = typer.Option("cpu", help="Training device: cpu, or a CUDA index such as 0."),
    time_limit_min: float | None = typer.Option(
        None, min=0.1, help="Training budget in minutes: the epochs are re-planned to fit (overrides --epochs)."),
    mesh_unit: str | None = typer.Option(None, help="Unit of a mesh file given as --model (mm, cm, m, inch)."),
    object_size: str = typer.Option("0.12,0.9", help="LO,HI: apparent object size in the renders, as a fraction of "
                                                     "the image's short side (the camera's range at the station)."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars and no ultralytics log."),
) -> None:
    """Offline phase: render domain-randomised images of the CAD model, train YOLO on them, export ONNX.

    Needs the 'train' extra (torch, torchvision, ultralytics: AGPL-3.0, onnx). Runs offline. Training logs
    go to stderr.
    """
    from twinspect.cad.loaders import load_model
    from twinspect.train import RandomizationConfig, TrainConfig
    from twinspect.train import train_detector as run_training

    if imgsz % 32:
        fail(f"--imgsz must be a multiple of 32 (the network stride), got {imgsz}")
    for m in model:
        if not m.is_file():
            fail(f"--model {m}: file not found")
    twins = [load_model(m, unit=mesh_unit) for m in model]
    if len({t.name for t in twins}) < len(twins):
        fail(f"--model: the models must have distinct names (they name the classes), got {[t.name for t in twins]}")
    try:
        lo, hi = (float(v) for v in object_size.split(","))
    except ValueError:
        fail(f"--object-size must be LO,HI (two fractions of the image's short side), got {object_size!r}")
    cfg = TrainConfig(images=images, epochs=epochs, imgsz=imgsz, batch=batch, seed=seed, architecture=architecture,
                      init_weights=None if init is None else str(init),
                      workers=workers, render_workers=render_workers, device=device,
                      time_limit_h=None if time_limit_min is None else time_limit_min / 60.0,
                      randomization=RandomizationConfig(object_size=(lo, hi)))
    with progress_bar(quiet or json_out) as update:
        res = run_training(twins[0] if len(twins) == 1 else twins, out, cfg, progress=update, verbose=not quiet)
    summary: dict[str, Any] = {
        "classes": [t.name for t in twins],
        "onnx": str(res.onnx_path), "detector_json": str(res.detector_json), "dataset": str(res.dataset.root),
        "images": images, "epochs": res.epochs_run, "epochs_planned": epochs, "imgsz": imgsz,
        "seconds": {"render": round(res.render_s, 1), "train": round(res.train_s, 1),
                    "export": round(res.export_s, 1),
                    "total": round(res.render_s + res.train_s + res.export_s, 1)},
        "synthetic_val_metrics": res.val_metrics,
    }
    if json_out:
        print_json(summary)
    elif not quiet:
        s = summary["seconds"]
        console.print(f"wrote [bold]{res.onnx_path}[/] and {res.detector_json.name}: rendered {images} images in "
                      f"{s['render']} s, trained {res.epochs_run} epochs in {s['train']} s, exported in "
                      f"{s['export']} s")


def bench_detect(
    model: Path | None = typer.Option(None, help="detector.onnx (its detector.json beside it); with --scene it may "
                                                 "be left out for --detector."),
    dataset: Path | None = typer.Option(None, help="BOP dataset with scene_gt.json (e.g. from twinspect synth)."),
    scene: Path | None = typer.Option(None, help="A BOP scene of several objects (DATASET/test/NNNNNN, with "
                                                 "scene_gt_info.json): each object scored against its bbox_visib."),
    detector: str = typer.Option("clutter", help="With --scene and no --model: the training-free detector "
                                                 "(clutter, plane or auto), run per object."),
    min_visible: float = typer.Option(0.9, min=0.0, max=1.0, help="With --scene: objects at least this visible."),
    cad: Path | None = typer.Option(None, help="CAD model for the GT boxes (default DATASET/models/assembly.json)."),
    conf: float = typer.Option(0.25, min=0.0, max=1.0, help="Operating score threshold for the box IoU."),
    limit: int | None = typer.Option(None, min=1, help="Only the first N frames."),
    threads: int = typer.Option(1, min=0, help="onnxruntime threads (0 = one per physical core)."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """mAP50, box IoU with the projected ground truth and ONNX inference ms of a trained detector; with --scene,
    per object of a real multi-object scene: box IoU with BOP's bbox_visib and the boxes on empty board."""
    from twinspect.bench.detect import IOU_TARGET
    from twinspect.bench.detect import bench_detect as run_bench

    if (dataset is None) == (scene is None):
        fail("give one of --dataset (a synthetic BOP dataset) or --scene (a BOP scene folder)")
    if scene is not None:
        _bench_detect_scene(scene, f"onnx:{model}" if model is not None else detector, min_visible, conf,
                            json_out, quiet)
        return
    if model is None:
        fail("--dataset needs --model (the detector.onnx to benchmark)")
    assert dataset is not None
    if not dataset.is_dir():
        fail(f"--dataset {dataset}: no such folder")
    with progress_bar(quiet or json_out) as update:
        report = run_bench(model, dataset, model_path=cad, conf_threshold=conf, limit=limit, threads=threads,
                           progress=update)
    if json_out:
        print_json(report)
        return
    if quiet:
        return
    from rich.table import Table

    t = Table(title=f"detector benchmark: {Path(report['detector']).name} on {report['n_frames']} frames")
    for c in ("mAP50", f"IoU >= {IOU_TARGET}", "mean IoU", "FP @ conf", "inference ms (median)", "p90",
              "with pre/post ms"):
        t.add_column(c)
    iou, ms = report["iou"], report["ms"]
    frac = iou[f"frac_ge_{IOU_TARGET}"]
    t.add_row(f"{report['map50']:.4f}", f"{100 * frac:.1f} %" if frac is not None else "-",
              f"{iou['mean']:.3f}" if iou["mean"] is not None else "-", str(report["false_positives_at_conf"]),
              f"{ms['inference_median']:.2f}", f"{ms['inference_p90']:.2f}", f"{ms['total_median']:.2f}")
    console.print(t)


def _bench_detect_scene(scene: Path, detector: str, min_visible: float, conf: float, json_out: bool,
                        quiet: bool) -> None:
    from twinspect.bench.scene import FOUND_IOU, bench_detect_scene

    if detector not in ("clutter", "plane", "auto") and not detector.startswith("onnx:"):
        fail(f"--detector must be clutter, plane or auto (or give --model detector.onnx), got {detector!r}")
    with progress_bar(quiet or json_out) as update:
        report = bench_detect_scene(scene, detector, min_visible=min_visible, conf_threshold=conf, progress=update)
    if json_out:
        print_json(report)
        return
    if quiet:
        return
    from rich.table import Table

    s = report["summary"]
    t = Table(title=f"{detector} on {scene}: {s['found']} of {s['objects']} found (box IoU >= {FOUND_IOU})"
                    + (f", {s['false_boxes']} boxes on empty board" if "false_boxes" in s else ""))
    for c in ("image", "object", "visible", "box IoU", "score", "s"):
        t.add_column(c)
    for r in report["objects"]:
        t.add_row(str(r["im_id"]), str(r["obj_id"]), f"{r['visible']:.2f}", f"{r['iou']:.3f}",
                  "-" if r["score"] is None else f"{r['score']:.3f}", f"{r['seconds']:.2f}")
    console.print(t)
