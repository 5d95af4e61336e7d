"""A blob fused onto a housing's top edge, hanging over the plate far below: most of its pixels lie where the
twin shows the plate, 100 mm nearer than it (an occluder's seed), yet it continues the housing's surface. It is
the housing's extra material, judged, and the plate is sound."""

from __future__ import annotations

import numpy as np

from twinspect.cad.model import Part, TwinModel


def _mesh(kind: str, size, centre):
    import trimesh

    m = trimesh.creation.box(extents=size) if kind == "box" else trimesh.creation.icosphere(3, radius=size)
    return np.asarray(m.vertices) + np.asarray(centre, float), np.asarray(m.faces)


def _rig(blob: bool) -> TwinModel:
    spec = [("plate", _mesh("box", (420, 300, 10), (-60, 0, 5)), (150, 150, 155)),
            ("housing", _mesh("box", (60, 80, 100), (-30, 0, 60)), (60, 120, 200)),
            ("block", _mesh("box", (30, 30, 20), (70, 50, 20)), (200, 60, 60))]
    if blob:  # a 12 mm ball on the housing's top edge away from the camera: seen over the plate
        spec.append(("lump", _mesh("sphere", 12.0, (-62.0, 0, 106.0)), (60, 120, 200)))
    items = [(Part(i, n, n, c), v, f, np.tile(np.array(c, np.uint8), (len(v), 1)))
             for i, (n, (v, f), c) in enumerate(spec)]
    return TwinModel.merge(items, "housing_rig")


def test_a_blob_hanging_over_a_far_surface_is_the_housing_s_extra_material():
    from twinspect.core import RGBDFrame
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.inspect import Inspector
    from twinspect.render import create_renderer
    from twinspect.synth.camera import look_at

    intr = CameraIntrinsics(572.4, 573.6, 320.0, 240.0, 640, 480)
    pose = look_at((300.0, -60.0, 520.0), (0.0, 0.0, 40.0))
    with create_renderer(_rig(True)) as r:
        seen = r.render(pose, intr)
    rng = np.random.default_rng(0)
    depth = np.where(seen.mask, seen.depth_mm + rng.normal(0, 0.2, seen.depth_mm.shape), 0).astype(np.float32)
    rgb = np.clip(np.rint(np.where(seen.mask[..., None], seen.rgb * 0.9, 40.0)
                          + rng.normal(0, 1.5, seen.rgb.shape)), 0, 255).astype(np.uint8)
    nominal = _rig(False)
    with Inspector(nominal) as ins:
        res = ins.inspect(RGBDFrame(rgb, depth, intr), initial_pose=pose)
    lump = seen.part_id == 3
    plate = res.render.part_id == 0
    assert np.count_nonzero(lump & plate) > 0.5 * np.count_nonzero(lump)  # the rig: it hangs over the plate
    got = [(v.part_name, v.verdict, v.evidence.get("reason")) for v in res.verdicts]
    assert [v.verdict for v in res.verdicts] == ["ok", "deformation", "ok"], got
    v = res.verdicts[1]
    assert np.count_nonzero(v.mask & lump) >= 0.7 * np.count_nonzero(lump), got
