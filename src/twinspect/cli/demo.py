"""``twinspect demo``: the first thing a new user runs."""

from __future__ import annotations

from pathlib import Path

import typer

from twinspect.cli.common import console


def demo(
    out: Path = typer.Option(Path("demo_out"), help="Output folder."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Render the digital twin of the LINEMOD ape (or a built-in mesh) at a few poses and write the images."""
    import numpy as np

    from twinspect.bench.render import _camera_for, default_benchmark_model, random_view_poses
    from twinspect.io.images import write_depth, write_rgb
    from twinspect.render import create_renderer

    model, name = default_benchmark_model()
    cam = _camera_for(640, 480)
    renderer = create_renderer(model, "moderngl")
    out = Path(out)
    for i, pose in enumerate(random_view_poses(model, cam, 4, seed=3, fill=0.6)):
        r = renderer.render(pose, cam)
        write_rgb(out / f"twin_{i:02d}_rgb.png", r.rgb)
        write_depth(out / f"twin_{i:02d}_depth.png", r.depth_mm, 0.1)
        d = r.depth_mm
        vis = np.zeros_like(d, dtype=np.uint8)
        if r.mask.any():
            lo, hi = d[r.mask].min(), d[r.mask].max()
            vis[r.mask] = (255 - 200 * (d[r.mask] - lo) / max(hi - lo, 1e-6)).astype(np.uint8)
        write_rgb(out / f"twin_{i:02d}_depth_vis.png", np.repeat(vis[..., None], 3, axis=2))
    renderer.close()
    if not quiet:
        console.print(f"rendered {name} at 4 poses: images in [bold]{out.resolve()}[/]")
