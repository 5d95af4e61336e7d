"""``twinspect bench ...``"""

from __future__ import annotations

from pathlib import Path

import typer

from twinspect.cli.common import console, fail, print_json, progress_bar

app = typer.Typer(no_args_is_help=True)


def _register_pose() -> None:
    from twinspect.cli.pose_cmd import pose
    from twinspect.cli.train_cmd import bench_detect

    app.command("pose")(pose)
    app.command("detect")(bench_detect)


@app.command("render")
def render(
    mesh: Path | None = typer.Option(None, help="Mesh or assembly file (default: the LINEMOD ape)."),
    mesh_unit: str = typer.Option("mm", help="Unit of the mesh file's coordinates (mm, cm, m, inch)."),
    width: int | None = typer.Option(None, help="One image width (with --height) instead of 640x480 + 1920x1080."),
    height: int | None = typer.Option(None),
    frames: int = typer.Option(50, min=1, help="Random poses per resolution."),
    engine: list[str] = typer.Option(None, help="Engines to run (default: every available one)."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
    plot: Path | None = typer.Option(None, help="Write a bar chart PNG here."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Init time, render ms/frame, write ms/frame and memory of every render engine, interleaved (paper Fig. 4)."""
    from twinspect.bench.render import bench_render, default_benchmark_model, plot_render_bench
    from twinspect.cad.loaders import load_model

    if (width is None) != (height is None):
        fail("give both --width and --height")
    if mesh is not None:
        model, name = load_model(mesh, unit=mesh_unit), str(mesh)
    else:
        model, name = default_benchmark_model()
    sizes = [(width, height)] if width and height is not None else None  # both or neither, checked above
    with progress_bar(quiet or json_out) as update:
        report = bench_render(model, name, sizes=sizes, frames=frames, engines=engine or None, progress=update)
    if plot is not None:
        plot_render_bench(report, plot)
    if json_out:
        print_json(report)
        return
    if quiet:
        return
    from rich.table import Table

    t = Table(title=f"render benchmark: {Path(report['model']).name}, {report['n_faces']} triangles")
    for c in ("engine", "size", "init s", "render ms (median)", "p90", "write ms", "RSS +MB"):
        t.add_column(c)
    for r in report["results"]:
        t.add_row(r["engine"], f"{r['width']}x{r['height']}", f"{r['init_s']:.3f}", f"{r['render_ms_median']:.2f}",
                  f"{r['render_ms_p90']:.2f}", f"{r['write_ms_median']:.2f}", f"{r['rss_delta_mb']:.0f}")
    console.print(t)
    for k, v in report["speedup"].items():
        console.print(f"{k}: {v}x")


@app.command("serve")
def serve(
    dataset: Path | None = typer.Option(None, help="BOP-layout dataset (default: a synthetic VGA one, made here)."),
    frames: int = typer.Option(20, min=1, help="Frames of the latency run."),
    repeats: int = typer.Option(1, min=1, help="Times each frame is posted (each under a new frame id)."),
    workers: list[int] = typer.Option(None, help="Worker counts of the throughput runs (default: 1 and 2)."),
    clients: int = typer.Option(4, min=1, help="Concurrent clients of the throughput runs."),
    per_client: int = typer.Option(6, min=1, help="Frames each client posts in a throughput run."),
    pose: str = typer.Option("global", help="global (the service estimates the pose) or given (the ground-truth "
                                            "pose is sent with each frame)."),
    fsync: bool = typer.Option(False, help="Start the services with --fsync (every commit waits for the disk)."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Latency of POST /inspect against the in-process Inspector.inspect on the same frames, and throughput."""
    from twinspect.bench.serve import bench_serve

    if pose not in ("global", "given"):
        fail(f"--pose must be global or given, got {pose!r}")
    if dataset is not None and not (dataset / "camera.json").is_file():
        fail(f"--dataset {dataset}: no camera.json (expected a BOP-layout dataset)")
    with progress_bar(quiet or json_out) as update:
        report = bench_serve(dataset, frames, repeats, tuple(workers or (1, 2)), clients, per_client, pose, update,
                             fsync)
    if json_out:
        print_json(report)
        return
    if quiet:
        return
    lat = report["latency"]
    console.print(f"{report['frames']} frames {report['resolution']}, pose {report['pose']}: in process "
                  f"{lat['inprocess_ms']['median']} ms median (p95 {lat['inprocess_ms']['p95']}), service "
                  f"{lat['service_ms']['median']} ms (p95 {lat['service_ms']['p95']}); the service adds "
                  f"{lat['added_ms']['median']} ms median (p95 {lat['added_ms']['p95']})")
    for k, t in report["throughput"].items():
        console.print(f"{k.replace('_', ' ')}, {t['clients']} clients: {t['frames_per_s']} frames/s "
                      f"(latency {t['latency_ms']['median']} ms median)")


@app.command("inspect")
def inspect(
    dataset: Path | None = typer.Option(None, help="BOP-layout dataset (default: a small synthetic VGA one, made "
                                                   "for the run in a temporary folder)."),
    scenes: int | None = typer.Option(None, min=1, help="At most this many scenes (default: 3 when generated, all "
                                                        "of --dataset)."),
    waypoints: int = typer.Option(3, min=1, help="Views per generated scene (the first estimated from scratch, the "
                                                 "others carried)."),
    seed: int = typer.Option(5, help="Seed of the generated set."),
    warmup: bool = typer.Option(True, help="Inspect the first frame once, untimed, before the timed run (lazy "
                                           "imports, render context)."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
    plot: Path | None = typer.Option(None, help="Write a stacked bar chart PNG of the stage medians here."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Per-stage timings of the whole pipeline (first frame of a scene vs carried frames) and peak RSS."""
    from twinspect.bench.inspect import bench_inspect, plot_inspect_bench

    if dataset is not None and not (dataset / "camera.json").is_file():
        fail(f"--dataset {dataset}: no camera.json (expected a BOP-layout dataset)")
    with progress_bar(quiet or json_out) as update:
        report = bench_inspect(dataset, scenes, waypoints, seed, update, warmup)
    if plot is not None:
        plot_inspect_bench(report, plot)
    if json_out:
        print_json(report)
        return
    if quiet:
        return
    _print_inspect(report)


def _print_inspect(report: dict) -> None:
    from rich.table import Table

    t = Table(title=f"pipeline stages, {report['frames']} frames {report['resolution']} ({report['scenes']} scenes), "
                    f"ms: median (p95, n)")
    t.add_column("stage")
    names = [g for g in ("first", "carried", "all") if report["groups"][g]["frames"]]
    for g in names:
        t.add_column(g)
    for k in report["groups"]["all"]["stages_ms"]:
        cells = []
        for g in names:
            s = report["groups"][g]["stages_ms"].get(k, {"n": 0})
            cells.append(f"{s['median']:.1f} ({s['p95']:.1f}, {s['n']})" if s["n"] else "-")
        t.add_row(k, *cells)
    console.print(t)
    console.print(f"peak RSS {report['peak_rss_mb']} MB (at start {report['rss_start_mb']} MB); "
                  f"first / carried total {report['ratios'].get('first_over_carried_total', '-')}x; "
                  f"{report['fallbacks']} carried views fell back to a pose from scratch, "
                  f"{report['pose_failed']} poses failed")


_register_pose()
