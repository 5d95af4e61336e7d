"""A flat-topped part slid along its support further than the local fit's correspondences reach: ICP on its top
(a plane) reads it in place, 0.3-0.7 mm for a 15 mm slide, and the vacated strip read as a crack 30-60 mm deep and
the part's new place as the tray's extra material. The refit also starts from where its silhouette says it went
(:func:`~twinspect.pose.local._slide_start`): it is ``position`` by about its slide, and nothing else is blamed."""

from __future__ import annotations

import numpy as np
import pytest

from tests.inspect.far_rig import inspect_far, mesh
from twinspect.cad.model import Part, Tolerance, TwinModel


def _rig(shift=(0.0, 0.0)) -> TwinModel:
    spec = [("tray", mesh("box", (600, 450, 10), (0, 0, 5)), (150, 150, 155)),
            ("block", mesh("box", (60, 60, 40), (shift[0], shift[1], 30)), (60, 120, 200)),
            ("bar", mesh("box", (40, 120, 25), (150, 40, 22.5)), (200, 60, 60))]
    items = [(Part(i, n, n, c, None if i == 0 else Tolerance(2.0, 5.0)), v, f, np.tile(np.array(c, np.uint8),
                                                                                         (len(v), 1)))
             for i, (n, (v, f), c) in enumerate(spec)]
    return TwinModel.merge(items, "tray_rig")


def _inspect(shift, seed: int = 0):
    return inspect_far(_rig(shift), _rig(), seed)[0]


@pytest.mark.parametrize("shift", [(15.0, 0.0), (0.0, -15.0), (-10.0, -10.0), (0.0, 8.0)])
def test_a_flat_topped_part_slid_beyond_the_fit_s_reach_is_moved_by_its_slide(shift):
    res = _inspect(shift)
    got = [(v.part_name, v.verdict, v.evidence.get("reason")) for v in res.verdicts]
    assert [v.verdict for v in res.verdicts] == ["ok", "position", "ok"], got
    ev = res.verdicts[1].evidence
    assert ev["refit_offset_mm"] == pytest.approx(float(np.hypot(*shift)), abs=2.5), ev


@pytest.mark.parametrize("seed", [0, 1])
def test_the_part_in_place_is_not_slid(seed):
    res = _inspect((0.0, 0.0), seed)
    got = [(v.part_name, v.verdict, v.evidence.get("reason")) for v in res.verdicts]
    assert [v.verdict for v in res.verdicts] == ["ok", "ok", "ok"], got
