import json

import numpy as np
import pytest

from tests.conftest import LMO, requires_lmo
from twinspect.cad import load_assembly, load_mesh, load_model
from twinspect.core import ModelError


@requires_lmo()
def test_ply_with_vertex_colors():
    m = load_mesh(LMO / "models" / "obj_000001.ply", unit="mm")
    assert m.n_faces == 11678 and len(m.vertices_mm) == 5841
    assert m.vertex_colors.std() > 5  # real colours, not a default grey
    assert m.diameter_mm == pytest.approx(102.099, abs=0.05)


def test_formats_and_units(tmp_path):
    import trimesh

    box = trimesh.creation.box(extents=(0.05, 0.02, 0.01))
    for ext in ("stl", "obj", "glb", "ply"):
        box.export(tmp_path / f"b.{ext}")
        m = load_mesh(tmp_path / f"b.{ext}", unit="m")
        np.testing.assert_allclose(m.extent_mm, [50, 20, 10], atol=1e-3)
    m = load_mesh(tmp_path / "b.stl", unit="inch")
    np.testing.assert_allclose(m.extent_mm, np.array([0.05, 0.02, 0.01]) * 25.4, atol=1e-4)


def test_a_mesh_without_colours_has_no_known_colour(tmp_path):
    """An STL (or any mesh of geometry only) says nothing of its colour: the part is grey with ``color_known``
    False (its colour is not judged); a coloured file's colour is known; in an assembly the declared colour is
    used where the mesh, asked for its own (``keep_mesh_colors``), has none."""
    import trimesh

    box = trimesh.creation.box(extents=(50, 20, 10))
    box.export(tmp_path / "plain.stl")
    plain = load_mesh(tmp_path / "plain.stl", unit="mm")
    assert not plain.parts[0].color_known and plain.parts[0].color_rgb == (180, 180, 180)
    box.visual.face_colors = [200, 30, 30, 255]
    box.export(tmp_path / "red.ply")
    red = load_mesh(tmp_path / "red.ply", unit="mm")
    assert red.parts[0].color_known and red.parts[0].color_rgb == (200, 30, 30)
    spec = {"name": "kit", "mesh_unit": "mm", "parts": [
        {"name": "a", "type": "a", "color": [10, 120, 200], "mesh": "plain.stl", "keep_mesh_colors": True},
        {"name": "b", "type": "b", "color": [10, 120, 200], "mesh": "red.ply", "keep_mesh_colors": True,
         "pose": {"R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_mm": [80, 0, 0]}}]}
    (tmp_path / "kit.json").write_text(json.dumps(spec))
    kit = load_assembly(tmp_path / "kit.json")
    assert all(p.color_known for p in kit.parts)
    cols = [kit.vertex_colors[kit.vertex_part == i] for i in range(2)]
    assert (cols[0] == [10, 120, 200]).all() and (cols[1] == [200, 30, 30]).all()


def test_mesh_bad_input(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        load_mesh(tmp_path / "nope.ply", unit="mm")
    (tmp_path / "empty.ply").write_bytes(b"")
    with pytest.raises(ModelError, match="empty.ply: mesh file is empty"):
        load_mesh(tmp_path / "empty.ply", unit="mm")
    with pytest.raises(ModelError, match="unit of a mesh file must be declared"):
        load_model(tmp_path / "x.stl")
    with pytest.raises(ModelError, match="unknown unit 'feet'"):
        load_mesh(tmp_path / "x.stl", unit="feet")


def _write(tmp_path, spec):
    p = tmp_path / "assembly.json"
    p.write_text(json.dumps(spec))
    return p


def test_assembly_mesh_and_primitive(tmp_path):
    import trimesh

    trimesh.creation.box(extents=(1, 1, 1)).export(tmp_path / "cube.stl")
    p = _write(tmp_path, {
        "name": "a", "mesh_unit": "cm",
        "parts": [
            {"name": "cube", "type": "c", "color": [1, 2, 3], "mesh": "cube.stl"},
            {"name": "rod", "type": "r", "color": [9, 9, 9],
             "primitive": {"kind": "cylinder", "radius_mm": 2, "height_mm": 40},
             "pose": {"R": [[0, -1, 0], [1, 0, 0], [0, 0, 1]], "t_mm": [0, 0, 30]}},
        ],
    })
    m = load_assembly(p)
    assert len(m.parts) == 2 and m.parts[1].type == "r"
    cube = m.vertices_mm[np.unique(m.faces[m.face_part == 0])]
    np.testing.assert_allclose(cube.max(0) - cube.min(0), [10, 10, 10], atol=1e-4)
    rod = m.vertices_mm[np.unique(m.faces[m.face_part == 1])]
    assert rod[:, 2].max() == pytest.approx(50.0)
    assert (m.vertex_colors[np.unique(m.faces[m.face_part == 1])] == 9).all()


@pytest.mark.parametrize(
    "change, message",
    [
        ({"mesh_unit": "feet"}, "mesh_unit"),
        ({"mesh_unit": None}, "no unit is declared"),
        ({"parts": [{"name": "x", "type": "t", "color": [1, 2, 3], "mesh": "missing.stl"}]},
         "missing.stl: mesh file not found"),
        ({"parts": [{"name": "x", "type": "t", "color": [1, 2, 300],
                     "primitive": {"kind": "box", "size_mm": [1, 1, 1]}}]}, r"parts\[0\] \('x'\)\.color"),
        ({"parts": [{"name": "x", "type": "t", "color": [1, 2, 3], "primitive": {"kind": "box", "size_mm": [1, 1, 1]},
                     "pose": {"R": [1, 0, 0, 0, 2, 0, 0, 0, 1]}}]}, r"parts\[0\] \('x'\)\.pose\.R"),
    ],
)
def test_assembly_errors_name_the_field(tmp_path, change, message):
    spec = {"name": "a", "mesh_unit": "mm",
            "parts": [{"name": "x", "type": "t", "color": [1, 2, 3], "mesh": "missing.stl"}]}
    spec.update(change)
    if spec["mesh_unit"] is None:
        del spec["mesh_unit"]
    with pytest.raises(ModelError, match=message) as info:
        load_assembly(_write(tmp_path, spec))
    assert "assembly.json" in str(info.value)
