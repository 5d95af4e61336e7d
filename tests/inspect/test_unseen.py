"""A part out of sight at its place, seen where it moved: a peg under a canopy, slid out from under it, stands in
the open next to the canopy. Its place shows too few pixels to judge; the nearer material next to it is the peg
moved (``position``, measured), not the canopy's or the plate's extra material. In place, or with a blob of
material where the moved peg would be seen, it is not."""

from __future__ import annotations

import numpy as np
import pytest

from twinspect.cad.model import Part, Tolerance, TwinModel

PEG = 3
# the others as they are judged in every case below (the pillar is out of sight under the canopy)
OTHERS = {"plate": "ok", "pillar": "unknown", "canopy": "ok", "block": "ok"}


def _cylinder(radius: float, height: float, centre):
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=32)
    return np.asarray(m.vertices) + np.asarray(centre, float), np.asarray(m.faces)


def _box(size, centre):
    import trimesh

    m = trimesh.creation.box(extents=size)
    return np.asarray(m.vertices) + np.asarray(centre, float), np.asarray(m.faces)


def _rig(peg_x: float = 3.0, blob=None) -> TwinModel:
    """A plate, a pillar holding a canopy 12 mm above it, a peg (its own type, with a tolerance) under the
    canopy, 5 mm in from its edge, and a block in the open; ``blob`` (size, centre) adds a lump to the plate."""
    spec = [("plate", _box((220, 160, 10), (0, 0, 5)), (150, 150, 155)),
            ("pillar", _box((12, 12, 12), (-25, 0, 16)), (90, 90, 95)),
            ("canopy", _box((64, 70, 5), (-18, 0, 24.5)), (60, 120, 200)),
            ("peg", _cylinder(6.0, 10.0, (peg_x, 0, 15)), (200, 180, 60)),
            ("block", _box((30, 30, 20), (-70, 50, 20)), (200, 60, 60))]
    if blob is not None:
        spec.append(("lump", _box(*blob), (150, 150, 155)))
    items = []
    for i, (name, (v, f), col) in enumerate(spec):
        tol = Tolerance(1.0, 10.0) if name == "peg" else None
        items.append((Part(i, name, name, col, tol), v, f, np.tile(np.array(col, np.uint8), (len(v), 1))))
    return TwinModel.merge(items, "canopy")


def _frame(model: TwinModel, seed: int):
    """``model`` seen from above on the canopy's open side (25 deg from vertical), with depth noise; returns the
    frame, the pose and the render."""
    from twinspect.core import RGBDFrame
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.render import create_renderer
    from twinspect.synth.camera import look_at

    intr = CameraIntrinsics(572.4, 573.6, 320.0, 240.0, 640, 480)
    pose = look_at((200.0, -30.0, 450.0), (0.0, 0.0, 15.0))
    with create_renderer(model) as r:
        render = r.render(pose, intr)
    rng = np.random.default_rng(seed)
    depth = np.where(render.mask, render.depth_mm + rng.normal(0, 0.2, render.depth_mm.shape), 0)
    rgb = np.where(render.mask[..., None], render.rgb * 0.9, 40.0) + rng.normal(0, 1.5, render.rgb.shape)
    frame = RGBDFrame(np.clip(np.rint(rgb), 0, 255).astype(np.uint8), depth.astype(np.float32), intr)
    return frame, pose, render


def _inspect(seen: TwinModel, seed: int = 0):
    from twinspect.inspect import Inspector

    nominal = _rig()
    frame, pose, _ = _frame(seen, seed)
    with Inspector(nominal) as ins:
        return ins.inspect(frame, initial_pose=pose)


@pytest.mark.parametrize("seed", [0, 1])
def test_a_part_out_of_sight_that_slid_into_the_open_is_a_position(seed):
    nominal = _rig()
    _, _, twin = _frame(nominal, seed)
    assert np.count_nonzero(twin.part_id == PEG) < 30  # the rig: the peg's place is out of sight
    res = _inspect(_rig(peg_x=15.0), seed)
    got = [(v.part_name, v.verdict, v.evidence.get("reason")) for v in res.verdicts]
    v = res.verdicts[PEG]
    assert v.verdict == "position", got
    assert v.evidence["offset_mm"] == pytest.approx(12.0, abs=2.0), dict(v.evidence)
    assert {w.part_name: w.verdict for i, w in enumerate(res.verdicts) if i != PEG} == OTHERS, got
    # its mask covers where it is seen now
    seen = _frame(_rig(peg_x=15.0), seed)[2].part_id == PEG
    assert np.count_nonzero(v.mask & seen) >= 0.7 * np.count_nonzero(seen)


def test_a_part_out_of_sight_in_place_stays_unknown_and_a_lump_beside_it_is_not_it():
    res = _inspect(_rig())
    assert res.verdicts[PEG].verdict == "unknown"
    assert {w.part_name: w.verdict for i, w in enumerate(res.verdicts) if i != PEG} == OTHERS
    # a lump of material on the plate where the moved peg would stand: extra material, the peg not moved
    res = _inspect(_rig(blob=((20, 20, 6), (15, 0, 13))))
    got = [(v.part_name, v.verdict, v.evidence.get("reason")) for v in res.verdicts]
    assert res.verdicts[PEG].verdict == "unknown", got
    assert res.verdicts[0].verdict == "deformation", got
