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


def _ring_state(block_depth_mm: float, verdicts=None):
    """A 24 x 24 px view of a tray floor (part 0, 1400 mm) and a block (part 1, columns 12 on) standing on it, and
    a 2 x 2 px blob (rows 9-10, columns 10-11) against the block's left edge, the frame's block at
    ``block_depth_mm``: the blob's ring holds 4 block pixels and 8 of the floor."""
    from types import SimpleNamespace

    pid = np.zeros((24, 24), np.int32)
    pid[:, 12:] = 1
    frame = np.where(pid == 1, block_depth_mm, 1400.0).astype(np.float32)
    blob = np.zeros((24, 24), bool)
    blob[9:11, 10:12] = True
    frame[blob] = 1299.0
    st = SimpleNamespace(render=SimpleNamespace(part_id=pid), frame=SimpleNamespace(depth_mm=frame),
                         cmp=SimpleNamespace(agreeing=np.ones((24, 24), bool), depth_threshold_mm=5.0),
                         verdict=dict(verdicts or {}), n=2)
    return st, SimpleNamespace(mask=blob)


def test_a_small_blob_on_a_part_s_rim_with_a_short_ring_is_that_part_s():
    """A blob whose ring continues the block on all of its 4 pixels there and none of the floor's (100 mm below)
    is the block's, though most of its pixels (and its ring) are the floor's; where the frame's block steps away
    from it (an occluder in front of the block), it stays the floor's; a region that continues a moved part is
    that part's however much of the floor it continues too."""
    from twinspect.inspect.structural import _fused_to

    st, blob = _ring_state(1300.0)
    assert _fused_to(st, blob, 0) == 1
    st, blob = _ring_state(1340.0)  # the block 40 mm behind the blob: not fused to it
    assert _fused_to(st, blob, 0) == 0
    st, blob = _ring_state(1300.0)
    st.frame.depth_mm[st.render.part_id == 0] = 1299.0  # the floor continues it too: its owner keeps it
    assert _fused_to(st, blob, 0) == 0
    st.verdict[1] = ("position", 1.0, None, {})  # unless the block was found moved: its overhang
    assert _fused_to(st, blob, 0) == 1
