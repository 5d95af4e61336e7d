"""Where the generator puts a part of another type in a place it does not fit: resting on what is below it (a
bolt too thick for a hole stands on the hole's rim), within a quarter millimetre, not a fixed step above it."""

from __future__ import annotations

import numpy as np
import pytest

from twinspect.synth.defects import REST_STEP_MM, interference_mm3, placement_into
from twinspect.synth.parts import SynthPart, cylinder


def _part(name: str, solid, at) -> SynthPart:
    pose = np.eye(4)
    pose[:3, 3] = at
    return SynthPart(name, name, (100, 100, 100), None, None, None, pose=pose).with_solid(solid)


@pytest.fixture(scope="module")
def plate_with_pegs():
    from manifold3d import Manifold

    def peg(radius: float, at) -> Manifold:  # 10 mm head above the plate, 12 mm shank in the hole
        head = cylinder(10.0, radius * 1.6, 48).translate([0, 0, 10.0])
        shank = cylinder(12.0, radius, 48).translate([0, 0, -2.0])
        return (head + shank).translate(list(at))

    holes = [cylinder(30.0, r + 0.05, 48).translate([x, 0.0, -5.0])
             for r, x in ((5.0, -30.0), (3.0, 30.0))]
    plate = Manifold.cube([120.0, 60.0, 10.0], center=True).translate([0.0, 0.0, 5.0])
    for h in holes:
        plate = plate - h
    return (_part("plate", plate, (0, 0, 0)), _part("thick", peg(5.0, (-30.0, 0.0, 0.0)), (-30.0, 0.0, 0.0)),
            _part("thin", peg(3.0, (30.0, 0.0, 0.0)), (30.0, 0.0, 0.0)))


def test_a_part_too_thick_for_a_place_rests_on_its_rim(plate_with_pegs):
    plate, thick, thin = plate_with_pegs
    up = np.array([0.0, 0.0, 1.0])
    T, extra = placement_into(thick, thin, up, [plate])
    moved = thick.transformed(T)
    v = np.asarray(moved.vertices)
    assert extra <= 1.0 and interference_mm3(moved.solid, [plate]) <= 1.0
    # centred on the thin peg's place, its shank's tip on the plate's top face (z = 10), not sunk, not floating
    assert (v[:, :2].min(0) + v[:, :2].max(0)) / 2 == pytest.approx([30.0, 0.0], abs=0.05)
    assert v[:, 2].min() == pytest.approx(10.0, abs=REST_STEP_MM + 0.05)


def test_a_part_that_fits_a_place_is_mounted_in_it(plate_with_pegs):
    plate, thick, thin = plate_with_pegs
    T, extra = placement_into(thin, thick, np.array([0.0, 0.0, 1.0]), [plate])
    assert extra <= 1.0
    assert T[:3, 3] == pytest.approx([-60.0, 0.0, 0.0], abs=1e-6)  # carried from its frame into the other's
