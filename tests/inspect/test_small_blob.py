"""Extra material of a few cm^3 seen from far (2.3 mm pixels, 1.7 mm noise: a tray of parts at 1.3 m in VGA): a blob
covers 10-40 pixels, most of them in the small part's edge band or hanging over the surface behind it. What the
frame resolves there (a region of the opening's 3 x 3 px, material fused to the part on a body of 2 x 2 px) is
judged; what it does not (noise, the sound part) stays ``ok``."""

from __future__ import annotations

import numpy as np
import pytest

from tests.inspect.far_rig import inspect_far, mesh
from twinspect.cad.model import Part, TwinModel

_R_1CM3 = (3.0 / (4.0 * np.pi) * 1000.0) ** (1 / 3)  # a ball of 1 cm^3, mm
_R_4CM3 = (3.0 / (4.0 * np.pi) * 4000.0) ** (1 / 3)


def _rig(blob: tuple[float, tuple[float, float, float]] | None) -> TwinModel:
    spec = [("tray", mesh("box", (600, 450, 10), (0, 0, 5)), (150, 150, 155)),
            ("block", mesh("box", (60, 60, 40), (0, 0, 30)), (60, 120, 200)),
            ("bar", mesh("box", (40, 120, 25), (150, 40, 22.5)), (200, 60, 60))]
    if blob is not None:
        spec.append(("lump", mesh("sphere", blob[0], blob[1]), (60, 120, 200)))
    items = [(Part(i, n, n, c), v, f, np.tile(np.array(c, np.uint8), (len(v), 1)))
             for i, (n, (v, f), c) in enumerate(spec)]
    return TwinModel.merge(items, "tray_rig")


def _inspect(blob, seed: int):
    res, seen = inspect_far(_rig(blob), _rig(None), seed)
    return res, seen.part_id == 3


@pytest.mark.parametrize("blob", [
    (_R_1CM3, (0.0, 0.0, 50.0 + 0.8 * _R_1CM3)),  # on the block's top face, 1 cm^3
    (_R_4CM3, (-31.0, 10.0, 50.0)),  # on the block's top edge away from the camera, seen over the tray
])
@pytest.mark.parametrize("seed", [0, 1])
def test_a_blob_of_a_few_cm3_seen_from_far_is_the_part_s_extra_material(blob, seed):
    res, lump = _inspect(blob, seed)
    got = [(v.part_name, v.verdict, v.evidence.get("reason")) for v in res.verdicts]
    assert [v.verdict for v in res.verdicts] == ["ok", "deformation", "ok"], got
    assert 8 <= np.count_nonzero(lump) <= 60, np.count_nonzero(lump)  # the rig: a few pixels seen
    v = res.verdicts[1]
    assert np.count_nonzero(v.mask & lump) >= 0.5 * np.count_nonzero(lump), got


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_sound_parts_seen_from_far_are_ok(seed):
    res, _ = _inspect(None, seed)
    got = [(v.part_name, v.verdict, v.evidence.get("reason")) for v in res.verdicts]
    assert [v.verdict for v in res.verdicts] == ["ok", "ok", "ok"], got
