"""``twinspect synth`` and ``twinspect example``"""

from __future__ import annotations

import time
from pathlib import Path

import typer

from twinspect.cli.common import console, fail, print_json, progress_bar


def synth(
    out: Path = typer.Option(..., help="Output dataset folder."),
    model: Path | None = typer.Option(None, help="assembly.json of the product (default: the built-in motor; "
                                                 "see 'twinspect example')."),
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
    executor: str = typer.Option("local", help="local (worker processes here) or ray (Ray workers: the "
                                               "distributed extra)."),
    ray_address: str | None = typer.Option(None, help="Ray cluster address for --executor ray (default: "
                                                      "RAY_ADDRESS, else a local Ray instance for the run)."),
    json_out: bool = typer.Option(False, "--json"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Generate a synthetic inspection dataset of an assembly (BOP + defects.json), defects derived from it."""
    from twinspect.io.atomic import prepare_output_dir
    from twinspect.synth.dataset import PRESETS, SynthConfig, generate_dataset
    from twinspect.synth.sensors import SENSOR_PROFILES, sensor_profile

    if preset not in PRESETS:
        fail(f"--preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    if resolution not in ("vga", "2mp"):
        fail(f"--resolution must be vga or 2mp, got {resolution!r}")
    if executor not in ("local", "ray"):
        fail(f"--executor must be local or ray, got {executor!r}")
    if sensor not in SENSOR_PROFILES:
        fail(f"--sensor must be one of {', '.join(SENSOR_PROFILES)}, got {sensor!r}")
    if model is not None and not model.is_file():
        fail(f"--model {model}: file not found (expected an assembly.json; 'twinspect example' writes some)")
    profile = sensor_profile(sensor) if depth_sigma_mm is None else sensor_profile(sensor, sigma_mm=depth_sigma_mm)
    cfg = SynthConfig(preset=preset, seed=seed, waypoints=waypoints, resolution=resolution, sensor=profile,
                      n_scenes=scenes)
    prepare_output_dir(out)
    t0 = time.perf_counter()
    with progress_bar(quiet or json_out) as update:
        info = generate_dataset(out, cfg, workers=workers, progress=update, model=model, executor=executor,
                                address=ray_address)
    summary = {"out": str(out), "model": info["assembly"]["source"], "scenes": info["n_scenes"],
               "waypoints": info["waypoints"], "frames": info["n_scenes"] * info["waypoints"],
               "defect_kinds": sorted(k for k, v in info["defect_kinds"].items() if v["applies"]),
               "notes": info["notes"], "seconds": round(time.perf_counter() - t0, 1)}
    if json_out:
        print_json(summary)
    elif not quiet:
        console.print(f"wrote {summary['frames']} frames of {summary['scenes']} scenes to [bold]{out}[/] "
                      f"in {summary['seconds']} s")
        for note in info["notes"]:
            console.print(f"[yellow]note:[/] {note}", highlight=False)


def example(
    name: str = typer.Argument(..., help="motor, lmo-tray or mechanical."),
    out: Path = typer.Option(..., help="Output folder: assembly.json and meshes/."),
    lmo: Path = typer.Option(Path("../shared/data/lmo"), help="lmo-tray: the LM-O folder (models/obj_0000NN.ply), "
                                                              "referenced, not copied."),
    json_out: bool = typer.Option(False, "--json"),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Write an example assembly (assembly.json + meshes) for 'twinspect synth --model' and 'inspect --model'."""
    from twinspect.synth.examples import EXAMPLES, write_example

    if name not in EXAMPLES:
        fail(f"example must be one of {', '.join(EXAMPLES)}, got {name!r}")
    path = write_example(name, out, lmo=lmo)
    if json_out:
        print_json({"example": name, "assembly": str(path)})
    elif not quiet:
        console.print(f"wrote [bold]{path}[/]")
