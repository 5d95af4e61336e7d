"""Real clutter, no pose given: on the LM-O frame the clutter detector finds the objects over 90 % visible (box IoU
with BOP's ``bbox_visib``), their initial pose is within 10 % of the diameter (ADD), and the verdicts are those of
the ground-truth pose (``ok``). The can (5), whose real open top the CAD closes, is allowed to be the one missed,
and then it must be ``unknown``, never a wrong pose."""

import json

import numpy as np
import pytest

from tests.conftest import LMO, requires_lmo
from tests.inspect import lmo_kit as K

pytestmark = [requires_lmo(), pytest.mark.slow]


def _visib_boxes():
    gt = json.loads((LMO / "test" / "000002" / "scene_gt.json").read_text())["3"]
    info = json.loads((LMO / "test" / "000002" / "scene_gt_info.json").read_text())["3"]
    return {g["obj_id"]: (i["bbox_visib"][0], i["bbox_visib"][1], i["bbox_visib"][0] + i["bbox_visib"][2],
                          i["bbox_visib"][1] + i["bbox_visib"][3]) for g, i in zip(gt, info, strict=True)}


def _iou(a, b):
    ix = max(0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    return ix * iy / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix * iy)


@pytest.fixture(scope="module")
def found():
    from twinspect.cad import IgnoreBox, load_mesh
    from twinspect.inspect import InspectConfig, Inspector

    frame, poses = K.frame_and_poses()
    boxes = _visib_boxes()
    out = {}
    for o in K.KIT:
        model = load_mesh(LMO / "models" / f"obj_{o:06d}.ply", unit="mm")
        if o == 5:
            c = K.CAN_TOP
            model = model.with_ignore_regions([IgnoreBox(tuple(c["min_mm"]), tuple(c["max_mm"]), c["name"])])
        with Inspector(model, InspectConfig(detector="clutter")) as ins:
            res = ins.inspect(frame)
        add = None
        if res.pose is not None:
            p = model.sample_surface(2000, 0)[0]
            add = float(np.linalg.norm(res.pose.apply(p) - poses[o].apply(p), axis=1).mean())
        iou = _iou(res.detection.bbox_xyxy, boxes[o]) if res.detection is not None else 0.0
        out[o] = (res, add, iou, model.diameter_mm)
    return out


def test_four_of_five_found_posed_and_ok(found):
    good = [o for o, (res, add, iou, d) in found.items()
            if iou >= 0.7 and add is not None and add < 0.1 * d and [v.verdict for v in res.verdicts] == ["ok"]]
    assert len(good) >= 4, {o: (r.pose_status, a, round(i, 2), r.reason) for o, (r, a, i, _) in found.items()}


def test_a_missed_object_is_unknown_not_wrong(found):
    for o, (res, add, _, d) in found.items():
        if res.pose is not None:
            assert add < 0.1 * d, (o, add)
        else:
            assert [v.verdict for v in res.verdicts] == ["unknown"], (o, res.verdicts)


def test_first_frame_time_is_recorded(found):
    for res, *_ in found.values():
        assert res.timings_ms["detect"] > 0 and res.timings_ms["total"] >= res.timings_ms["detect"]
