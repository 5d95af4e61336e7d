"""``twinspect demo``: the first thing a new user runs."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from twinspect.cli.common import console, progress_bar


def demo(
    out: Path = typer.Option(Path("demo_out"), help="Output folder."),
    seed: int = typer.Option(0, help="Seed of the synthetic dataset."),
    bench_frames: int = typer.Option(10, min=1, help="Poses per resolution for the render-engine chart."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Write the motor example, make its small synthetic dataset, inspect it, evaluate it and write an HTML report."""
    from twinspect.bench.render import bench_render, plot_render_bench
    from twinspect.cad import load_assembly
    from twinspect.evaluate.defects import evaluate_dataset
    from twinspect.inspect import Inspector
    from twinspect.inspect.dataset import inspect_dataset
    from twinspect.io.atomic import write_json
    from twinspect.report import build_report
    from twinspect.synth import SynthConfig, generate_dataset
    from twinspect.synth.examples import write_example

    out = Path(out)
    t0 = time.perf_counter()
    ds, pred, rep = out / "dataset", out / "predictions", out / "report"
    with progress_bar(quiet) as update:
        if not (ds / "dataset_info.json").is_file():
            assembly = write_example("motor", out / "motor")
            generate_dataset(ds, SynthConfig(preset="small", seed=seed), progress=update, model=assembly)
        with Inspector(load_assembly(ds / "models" / "assembly.json")) as ins:
            inspect_dataset(ds, pred, ins, images=True, progress=update)
        evaluation = evaluate_dataset(ds, pred, progress=update)
        write_json(out / "evaluation.json", evaluation)
        bench = bench_render(frames=bench_frames, progress=update)
        write_json(out / "bench_render.json", bench)
        plot_render_bench(bench, out / "bench_render.png")
    index = build_report(ds, pred, evaluation, rep, bench_plot=out / "bench_render.png")
    if not quiet:
        v = evaluation["verdicts"]
        console.print(f"mean per-part F1 {v['mean_f1']:.3f}; mean IoU "
                      + ", ".join(f"{c} {d['mean_iou']:.2f}" for c, d in evaluation["mean_iou"].items()))
        console.print(f"report: [bold]{index.resolve()}[/] ({time.perf_counter() - t0:.0f} s)")
