"""Real data: the LM-O can (obj 5, defect-free, partly occluded) inspected against its CAD twin."""

import numpy as np

from tests.conftest import LMO, requires_lmo


@requires_lmo()
def test_lmo_can_occluders_are_not_defects():
    from twinspect.cad import load_mesh
    from twinspect.inspect import Inspector
    from twinspect.io import load_bop_frame

    frame, gt, _ = load_bop_frame(LMO / "test" / "000002", 3, LMO / "camera.json")
    can = next(g for g in gt if g.obj_id == 5)
    model = load_mesh(LMO / "models" / "obj_000005.ply", unit="mm")
    with Inspector(model) as ins:
        res = ins.inspect(frame, initial_pose=can.pose, pose_source="external")
    assert res.pose_status == "ok", res.reason
    c = res.comparison
    visible = res.render.mask
    # the objects in front of the can (ape, glue, ...) are recognised as occluders, not judged
    assert (c.occluded & visible).sum() > 200
    assert not (c.nearer & visible & ~c.occluded).sum() > 0.01 * visible.sum()
    assert all(v.verdict != "deformation" for v in res.verdicts)
    # Known twin-vs-reality gap: the real can's open top shows depth ~5 cm behind the closed CAD lid, which
    # is flagged as missing material on ~11 % of the visible pixels (the RGB shows the opening); nothing else is.
    flagged = (c.nearer | c.farther | c.color) & visible & ~c.occluded
    assert flagged.sum() / (visible & ~c.occluded).sum() < 0.15
    assert np.isfinite(c.depth_threshold_mm)


@requires_lmo()
def test_lmo_can_with_its_open_top_declared():
    """Declaring the CAD's lid (the upward faces at model z 8..27 mm, which the scan put over the real can's
    opening) as a don't-care region removes the opening from judging, and the Kinect's bleeding depth edges are
    measured (a 3 px band): no visible pixel stays flagged (11 % without the region) and the can is ``ok``."""
    from twinspect.cad import IgnoreBox, load_mesh
    from twinspect.inspect import Inspector
    from twinspect.io import load_bop_frame

    frame, gt, _ = load_bop_frame(LMO / "test" / "000002", 3, LMO / "camera.json")
    can = next(g for g in gt if g.obj_id == 5)
    model = load_mesh(LMO / "models" / "obj_000005.ply", unit="mm").with_ignore_regions(
        [IgnoreBox((-40.0, -71.0, 8.0), (41.0, 77.0, 28.0), "open top")])
    with Inspector(model) as ins:
        res = ins.inspect(frame, initial_pose=can.pose, pose_source="external")
    assert res.pose_status == "ok", res.reason
    c = res.comparison
    visible = res.render.mask & ~(c.occluded & ~c.ignored)  # unoccluded can pixels, the ignored ones included
    assert (c.ignored & visible).sum() > 0.3 * visible.sum()
    assert c.silhouette_band_px >= 1
    flagged = (c.nearer | c.farther | c.color) & visible & ~c.occluded
    assert flagged.sum() / visible.sum() < 0.01
    assert [v.verdict for v in res.verdicts] == ["ok"]

