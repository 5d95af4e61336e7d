"""``twinspect calibrate``: teach the station on good parts (a station file for ``inspect --station``)."""

from __future__ import annotations

from pathlib import Path

import typer

from twinspect.cli.common import console, fail, print_json


def calibrate(
    model: Path = typer.Option(..., help="assembly.json or a mesh file (with --mesh-unit)."),
    camera: Path = typer.Option(..., help="BOP camera.json (intrinsics; depth_scale if present)."),
    good: list[str] = typer.Option(..., help="A defect-free frame as RGB,DEPTH[,POSE] (repeatable; POSE: an "
                                             "external pose JSON, else the pose is estimated)."),
    out: Path = typer.Option(..., help="The station file to write (JSON)."),
    depth_scale: float | None = typer.Option(None, help="mm per depth unit (overrides camera.json)."),
    mesh_unit: str | None = typer.Option(None, help="Unit of a mesh file given as --model (mm, cm, m, inch)."),
    json_out: bool = typer.Option(False, "--json"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Learn the station's sensor model and every part's good depth bias, spread and colour from good frames."""
    from twinspect.cad import load_model
    from twinspect.core.frame import RGBDFrame
    from twinspect.inspect import Inspector
    from twinspect.inspect.station import learn_station, write_station
    from twinspect.io.bop import read_camera_json
    from twinspect.io.images import read_depth, read_rgb
    from twinspect.pose import read_pose_file

    intr, file_scale = read_camera_json(camera)
    scale = depth_scale if depth_scale is not None else file_scale
    if scale is None:
        fail(f"unknown depth scale: {camera} has no depth_scale; pass --depth-scale (mm per depth unit)")
    twin = load_model(model, unit=mesh_unit)
    results = []
    with Inspector(twin) as ins:
        for spec in good:
            items = spec.split(",")
            if len(items) not in (2, 3):
                fail(f"--good {spec!r}: expected RGB,DEPTH or RGB,DEPTH,POSE")
            frame = RGBDFrame(read_rgb(Path(items[0]), intr), read_depth(Path(items[1]), scale, intr), intr)
            initial = read_pose_file(Path(items[2]))[0] if len(items) == 3 else None
            results.append(ins.inspect(frame, initial_pose=initial))
    station = learn_station(results, twin.name, [p.name for p in twin.parts])
    write_station(station, out)
    sensor = station.sensor.to_dict()
    summary = {"out": str(out), "frames": station.frames, "parts": len(station.parts), "sensor": sensor}
    if json_out:
        print_json(summary)
    elif not quiet:
        s = sensor["at_mid_range"]
        console.print(f"station from {station.frames} good frame(s), {len(station.parts)} part(s): noise "
                      f"{s['noise_mm']} mm, step {s['step_mm']} mm at {s['range_mm']} mm -> [bold]{out}[/]")
