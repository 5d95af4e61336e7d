"""A camera far from small parts: VGA at 1.3 m over a tray (2.2 mm pixels, 1.7 mm depth noise), as the LM-O tray's
paper frames see its objects; the frame is the seen model rendered with noise, inspected against the nominal one."""

from __future__ import annotations

import numpy as np

from twinspect.cad.model import TwinModel


def mesh(kind: str, size, centre) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (mm) and faces of a box of extents ``size`` or a ball of radius ``size`` at ``centre``."""
    import trimesh

    m = trimesh.creation.box(extents=size) if kind == "box" else trimesh.creation.icosphere(3, radius=size)
    return np.asarray(m.vertices) + np.asarray(centre, float), np.asarray(m.faces)


def inspect_far(seen_model: TwinModel, nominal: TwinModel, seed: int):
    """``(InspectResult, seen render)`` of ``seen_model``'s simulated frame inspected against ``nominal``."""
    from twinspect.core import RGBDFrame
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.inspect import Inspector
    from twinspect.render import create_renderer
    from twinspect.synth.camera import look_at

    intr = CameraIntrinsics(572.4, 573.6, 320.0, 240.0, 640, 480)
    pose = look_at((500.0, -400.0, 1150.0), (0.0, 0.0, 30.0))
    with create_renderer(seen_model) as r:
        seen = r.render(pose, intr)
    rng = np.random.default_rng(seed)
    depth = np.where(seen.mask, seen.depth_mm + rng.normal(0, 1.7, seen.depth_mm.shape), 0).astype(np.float32)
    rgb = np.clip(np.rint(np.where(seen.mask[..., None], seen.rgb * 0.9, 40.0)
                          + rng.normal(0, 1.5, seen.rgb.shape)), 0, 255).astype(np.uint8)
    with Inspector(nominal) as ins:
        return ins.inspect(RGBDFrame(rgb, depth, intr), initial_pose=pose), seen
