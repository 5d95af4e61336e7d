"""Assembly files: a NaN translation or vertex, or a file nested 5000 deep, is a ModelError naming the file
and the part."""

import json

import numpy as np
import pytest
import trimesh

from twinspect.cad import load_assembly, load_model
from twinspect.core import ModelError

BOX = {"kind": "box", "size_mm": [10, 10, 10]}


def _spec(**part):
    return {"name": "a", "mesh_unit": "mm", "parts": [
        {"name": "plate", "type": "p", "color": [1, 2, 3], "primitive": BOX},
        {"name": "coil_07", "type": "c", "color": [4, 5, 6], "primitive": BOX, **part}]}


def test_nan_translation_names_file_and_part(tmp_path):
    p = tmp_path / "assembly.json"
    p.write_text(json.dumps(_spec(pose={"t_mm": [float("nan"), 0, 0]})))  # json writes the NaN literal
    with pytest.raises(ModelError, match=r"assembly\.json: invalid assembly file: parts\[1\] \('coil_07'\)\.pose"
                                         r"\.t_mm: .*finite") as info:
        load_assembly(p)
    assert str(p) in str(info.value)


def test_nan_vertex_names_file_mesh_and_part(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    v[2, 1] = np.nan
    trimesh.Trimesh(v, [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]], process=False).export(tmp_path / "c.ply")
    spec = _spec()
    spec["parts"][1] = {"name": "coil_07", "type": "c", "color": [4, 5, 6], "mesh": "c.ply"}
    p = tmp_path / "assembly.json"
    p.write_text(json.dumps(spec))
    with pytest.raises(ModelError, match=r"assembly\.json: parts\[1\] \('coil_07'\): .*c\.ply: 1 of 4 vertices are "
                                         r"not finite"):
        load_assembly(p)


def test_deep_assembly_file(tmp_path):
    p = tmp_path / "assembly.json"
    p.write_text('{"parts": ' + "[" * 5000 + "]" * 5000 + "}")
    with pytest.raises(ModelError, match=r"assembly\.json: JSON nested too deep"):
        load_model(p)
