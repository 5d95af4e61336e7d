"""``twinspect evaluate``: predictions against a dataset's ground truth."""

from __future__ import annotations

from pathlib import Path

import typer

from twinspect.cli.common import console, fail, print_json, progress_bar
from twinspect.cli.inspect_cmd import build_inspector


def evaluate(
    dataset: Path = typer.Option(..., help="Dataset with ground truth."),
    predictions: Path | None = typer.Option(None, help="Output of twinspect inspect --dataset (default: run it)."),
    out: Path | None = typer.Option(None, help="Write evaluation.json here (and predictions when run)."),
    method: str = typer.Option("twinspect", help="Judging method when the predictions are run here: twinspect or "
                                                 "paper (the baseline)."),
    allow_missing: bool = typer.Option(False, "--allow-missing",
                                       help="Score the frames that have predictions; count and report the others as "
                                            "missing (without it a missing prediction is an error)."),
    json_out: bool = typer.Option(False, "--json"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Mean IoU per category (paper Table 1), per-part verdict P/R/F1, false alarms, pose errors, latency."""
    from twinspect.evaluate.defects import evaluate_dataset
    from twinspect.io.atomic import prepare_output_dir, write_json

    if not dataset.is_dir():
        fail(f"--dataset {dataset}: no such folder")
    if predictions is not None and not predictions.is_dir():
        fail(f"--predictions {predictions}: no such folder (the output of twinspect inspect --dataset)")
    if out is not None:
        prepare_output_dir(out)
    if predictions is None:
        from twinspect.inspect.dataset import inspect_dataset

        predictions = out or dataset.parent / f"{dataset.name}_predictions"
        ins = build_inspector(dataset / "models" / "assembly.json", None, "plane", "moderngl", method=method)
        with progress_bar(quiet or json_out) as update:
            inspect_dataset(dataset, predictions, ins, images=False, progress=update)
    with progress_bar(quiet or json_out) as update:
        report = evaluate_dataset(dataset, predictions, progress=update, allow_missing=allow_missing)
    if out is not None:
        write_json(Path(out) / "evaluation.json", report)
    if json_out:
        print_json(report)
        return
    if quiet:
        return
    from rich.table import Table

    t = Table(title=f"{dataset}: {report['n_scenes']} scenes, {report['n_frames']} frames")
    # resolvable: over the defects whose true size reaches the frame's detection limits (below: views left out)
    for c in ("category", "IoU", "prec", "rec", "F1", "n", "IoU res", "F1 res", "below"):
        t.add_column(c)
    per = report["verdicts"]["per_category"]
    res = report["resolvable"]

    def num(v: float | None) -> str:
        return "-" if v is None else f"{v:.3f}"

    for c, v in per.items():
        rv = res["verdicts"]["per_category"][c]
        t.add_row(c, num(report["mean_iou"].get(c, {}).get("mean_iou")), num(v["precision"]), num(v["recall"]),
                  num(v["f1"]), str(v["support"]), num(res["mean_iou"].get(c, {}).get("mean_iou")),
                  num(rv["f1"]) if rv["support"] else "-", str(res["views_below_limit"].get(c, 0)))
    console.print(t)
    console.print(f"mean F1 {num(report['verdicts']['mean_f1'])} (over the defects the frames resolve: "
                  f"{num(res['verdicts']['mean_f1'])}); defect-free frames with a false defect: "
                  f"{num(report['defect_free_frames_with_false_defect'])}")
    missing = report["missing"]
    if missing["frames"]:
        console.print(f"[bold yellow]{missing['frames']} frames of {len(missing['scenes'])} scenes have no "
                      "prediction: not scored (listed under 'missing' in the JSON report)[/]")
