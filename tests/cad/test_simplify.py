"""The lighter copy for the pose search: parts, colours and shape kept in fewer triangles."""

import numpy as np
import pytest
import trimesh

from twinspect.cad.model import Part, TwinModel
from twinspect.cad.simplify import simplification_error_mm, simplified
from twinspect.core import ModelError


def dense(model: TwinModel, times: int = 3) -> TwinModel:
    """``model`` with every triangle split in four ``times`` times (the same surface, 4^times the triangles)."""
    items = []
    for part in model.parts:
        f = model.faces[model.face_part == part.index]
        used, inv = np.unique(f, return_inverse=True)
        v, f = model.vertices_mm[used], inv.reshape(-1, 3)
        for _ in range(times):
            v, f = trimesh.remesh.subdivide(v, f)
        col = model.vertex_colors[used[0]]
        items.append((part, v, f, np.tile(col, (len(v), 1))))
    return TwinModel.merge(items, model.name, model.symmetry_order, model.ignore_regions)


def test_sphere_and_box():
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=50.0)  # 20480 faces
    box = trimesh.creation.box((40, 30, 20))
    box.apply_translation((120, 0, 0))
    items = [(Part(0, "ball", "ball", (200, 40, 40)), sphere.vertices, sphere.faces,
              np.tile((200, 40, 40), (len(sphere.vertices), 1))),
             (Part(1, "block", "block", (30, 30, 220)), box.vertices, box.faces,
              np.tile((30, 30, 220), (len(box.vertices), 1)))]
    model = TwinModel.merge(items, "pair", symmetry_order=1)
    light = simplified(model, 2000)
    assert light.n_faces <= 2100 and [p.name for p in light.parts] == ["ball", "block"]
    assert np.count_nonzero(light.face_part == 1) == 12  # the small part stays as it was
    ball = light.vertex_colors[np.unique(light.faces[light.face_part == 0])]
    assert np.all(np.abs(ball.astype(int) - (200, 40, 40)) <= 1)
    assert simplification_error_mm(model, light) < 0.5
    assert simplified(model, 50_000) is model
    with pytest.raises(ModelError, match="max_faces"):
        simplified(model, 0)


def test_dense_motor_keeps_its_shape():
    from twinspect.synth.scenes import motor_like_model

    motor = motor_like_model()
    hi = dense(motor)
    assert hi.n_faces == 64 * motor.n_faces
    light = simplified(hi, 3000)
    assert light.n_faces < 0.2 * hi.n_faces and light.symmetry_order == motor.symmetry_order
    assert simplification_error_mm(hi, light) < 0.05  # flat faces: decimation recovers them


def test_inspector_searches_on_a_copy_only_when_the_model_is_dense():
    from dataclasses import replace

    from twinspect.inspect import InspectConfig, Inspector
    from twinspect.synth.scenes import motor_like_model

    motor = motor_like_model()
    with Inspector(motor) as ins:
        assert ins.search_model() == (motor, ins.renderer)
    cfg = InspectConfig()
    cfg = replace(cfg, initial=replace(cfg.initial, search_max_faces=3000))
    hi = dense(motor)
    hi_faces = hi.n_faces
    with Inspector(hi, cfg) as ins:
        light, renderer = ins.search_model()
        assert light.n_faces < hi_faces / 5 and renderer is not ins.renderer and renderer.model is light
        assert ins.search_model()[0] is light  # made once
