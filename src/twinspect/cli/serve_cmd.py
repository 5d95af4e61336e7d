"""``twinspect serve``: the station service (FastAPI + uvicorn, imported only when it starts)."""

from __future__ import annotations

from pathlib import Path

import typer


def serve(
    model: Path = typer.Option(..., help="assembly.json or a mesh file (with --mesh-unit)."),
    camera: Path = typer.Option(..., help="BOP camera.json of the station (intrinsics; depth_scale if present)."),
    out: Path = typer.Option(..., help="Store folder: results.sqlite and images/<frame id>/."),
    station: Path | None = typer.Option(None, help="A station file from 'twinspect calibrate' (teach-in)."),
    detector: str = typer.Option("auto", help="auto (training-free: plane, then clutter), plane, clutter or "
                                 "onnx:PATH."),
    renderer: str = typer.Option("moderngl", help="moderngl, pyrender or open3d."),
    method: str = typer.Option("twinspect", help="twinspect or paper (the baseline)."),
    mesh_unit: str | None = typer.Option(None, help="Unit of a mesh file given as --model (mm, cm, m, inch)."),
    host: str = typer.Option("127.0.0.1", help="Address to listen on (0.0.0.0: every interface)."),
    port: int = typer.Option(8400, help="Port (0: any free one; the one taken is printed)."),
    workers: int = typer.Option(1, min=1, help="Worker processes, each with its own renderer and detector."),
    queue: int = typer.Option(8, min=0, help="Frames that may wait for a worker; more are answered 503."),
    recent: int = typer.Option(10, min=1, help="Parts listed on the live page."),
    images: bool = typer.Option(True, help="Write overlay, heatmaps and defect crops of every frame."),
    fsync: bool = typer.Option(False, help="Wait for the disk on every answer's commit: answered frames survive a "
                               "power loss too (a few ms per frame). Without, they survive a crash of the service."),
) -> None:
    """Serve inspections over HTTP: POST /inspect, GET /results, /health, and a live station page at /."""
    from twinspect.serve import ServeSettings
    from twinspect.serve import serve as run_service

    run_service(ServeSettings(model=model, camera=camera, out=out, station=station, detector=detector,
                              renderer=renderer, method=method, mesh_unit=mesh_unit, host=host, port=port,
                              workers=workers, queue=queue, recent=recent, images=images,
                              fsync=fsync))
