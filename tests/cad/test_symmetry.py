"""A part's rotational symmetry from its geometry, and a local fit's turn about it taken out: a bolt spun in its
hole is where it should be."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from twinspect.cad.symmetry import part_spin, reduce_spin


def _samples(mesh: trimesh.Trimesh, n: int = 4000) -> np.ndarray:
    return np.asarray(trimesh.sample.sample_surface(mesh, n, seed=3)[0])


def _centre(mesh: trimesh.Trimesh) -> np.ndarray:
    return (mesh.area_faces[:, None] * mesh.triangles_center).sum(0) / mesh.area


def _turn(axis, deg: float, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = trimesh.transformations.rotation_matrix(np.radians(deg), axis, centre)
    return np.asarray(T)


def test_a_cylinder_is_continuous_about_its_axis_and_a_box_two_fold():
    cyl = trimesh.creation.cylinder(radius=10.0, height=40.0, sections=64)
    cyl.apply_transform(_turn((1, 0, 0), 90.0))  # axis along y
    s = part_spin(_samples(cyl))
    assert s is not None and s.order == 0
    assert abs(s.axis @ [0.0, 1.0, 0.0]) == pytest.approx(1.0, abs=0.01)
    hexbolt = trimesh.creation.cylinder(radius=8.0, height=6.0, sections=6).union(
        trimesh.creation.cylinder(radius=4.0, height=30.0, sections=48))
    assert part_spin(_samples(hexbolt)).order in (0, 6)  # a hex head is round to 1 % of the bolt's size
    box = trimesh.creation.box((60.0, 30.0, 10.0))
    b = part_spin(_samples(box))
    assert b is not None and b.order == 2


def test_a_part_without_symmetry_has_none():
    ell = trimesh.creation.box((60.0, 10.0, 10.0)).union(
        trimesh.creation.box((10.0, 40.0, 10.0)).apply_translation((25.0, 15.0, 0.0)))
    assert part_spin(_samples(ell)) is None


def test_the_turn_about_the_axis_is_taken_out_of_a_motion():
    cyl = trimesh.creation.cylinder(radius=10.0, height=40.0, sections=64)
    cyl.apply_translation((50.0, -20.0, 5.0))
    s = part_spin(_samples(cyl), centre_mm=_centre(cyl))
    assert s is not None and s.order == 0
    lift = np.eye(4)
    lift[2, 3] = 12.0
    spun = lift @ _turn((0, 0, 1), 73.0, (50.0, -20.0, 5.0))  # spun about its own axis, then lifted
    seen = reduce_spin(spun, s)
    assert np.degrees(np.arccos(np.clip((np.trace(seen[:3, :3]) - 1) / 2, -1, 1))) < 1.0
    c = np.array([50.0, -20.0, 5.0])
    assert seen[:3, :3] @ c + seen[:3, 3] - c == pytest.approx([0.0, 0.0, 12.0], abs=0.3)
    # a tilt of the axis stays: it is not a symmetry
    tilted = reduce_spin(_turn((1, 0, 0), 20.0, (50.0, -20.0, 5.0)), s)
    assert np.degrees(np.arccos(np.clip((np.trace(tilted[:3, :3]) - 1) / 2, -1, 1))) == pytest.approx(20.0, abs=1.0)
    # two-fold: a half turn comes out, a quarter turn stays a quarter turn
    box = trimesh.creation.box((60.0, 30.0, 10.0))
    b = part_spin(_samples(box))
    half = reduce_spin(_turn(b.axis, 178.0), b)
    assert np.degrees(np.arccos(np.clip((np.trace(half[:3, :3]) - 1) / 2, -1, 1))) == pytest.approx(2.0, abs=1.0)
    quarter = reduce_spin(_turn(b.axis, 90.0), b)
    assert np.degrees(np.arccos(np.clip((np.trace(quarter[:3, :3]) - 1) / 2, -1, 1))) == pytest.approx(90.0, abs=1.0)
