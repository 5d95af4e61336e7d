"""``twinspect synth``"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from twinspect.cli.common import console, fail, print_json, progress_bar


def synth(
    out: Path = typer.Option(..., help="Output dataset folder."),
    preset: str = typer.Option("small", help="small (tests, demo) or paper (the paper's defect mix)."),
    seed: int = typer.Option(0, help="Random seed: the same seed gives a byte-identical dataset."),
    waypoints: int | None = typer.Option(None, min=1, help="Camera waypoints per scene (small: 2, paper: 5)."),
    scenes: int | None = typer.Option(None, min=1, help="Number of scenes (default: the preset's 10 or 95); more "
                                                         "repeat the preset's mix, each pass from its own seed."),
    resolution: str = typer.Option("vga", help="vga (640x480) or 2mp (1600x1200)."),
    sensor: str = typer.Option("ensenso", help="Depth sensor profile: ensenso (the paper's camera), kinect_v1, "
                                                "realsense_d415 or azure_kinect."),
    depth_sigma_mm: float | None = typer.Option(None, min=0.0, help="Depth noise sigma at the profile's "
                                                                    "reference range (default: the profile's)."),
    workers: int = typer.Option(1, min=1, help="Worker processes."),
    json_out: bool = typer.Option(False, "--json"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Generate a synthetic axial-flux-motor inspection dataset (BOP + defects.json)."""
    from twinspect.io.atomic import prepare_output_dir
    from twinspect.synth.dataset import PRESETS, SynthConfig, generate_dataset
    from twinspect.synth.sensors import SENSOR_PROFILES, sensor_profile

    if preset not in PRESETS:
        fail(f"--preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    if resolution not in ("vga", "2mp"):
        fail(f"--resolution must be vga or 2mp, got {resolution!r}")
    if sensor not in SENSOR_PROFILES:
        fail(f"--sensor must be one of {', '.join(SENSOR_PROFILES)}, got {sensor!r}")
    profile = sensor_profile(sensor) if depth_sigma_mm is None else sensor_profile(sensor, sigma_mm=depth_sigma_mm)
    cfg = SynthConfig(preset=preset, seed=seed, waypoints=waypoints, resolution=resolution, sensor=profile,
                      n_scenes=scenes)
    prepare_output_dir(out)
    t0 = time.perf_counter()
    with progress_bar(quiet or json_out) as update:
        info = generate_dataset(out, cfg, workers=workers, progress=update)
    summary = {"out": str(out), "scenes": info["n_scenes"], "waypoints": info["waypoints"],
               "frames": info["n_scenes"] * info["waypoints"], "seconds": round(time.perf_counter() - t0, 1)}
    if json_out:
        print_json(summary)
    elif not quiet:
        console.print(f"wrote {summary['frames']} frames of {summary['scenes']} scenes to [bold]{out}[/] "
                      f"in {summary['seconds']} s")
