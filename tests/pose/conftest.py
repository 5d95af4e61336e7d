"""Fixtures for pose tests: one motor-like simulator and renderer per session, scenes cached by seed."""

from __future__ import annotations

import numpy as np
import pytest

from twinspect.cad.model import Part, TwinModel
from twinspect.render import create_renderer
from twinspect.synth.scenes import SceneSimulator, box_part, motor_like_model


def bracket_model() -> TwinModel:
    """An asymmetric L-bracket (base, upright, a block) of three coloured boxes, z up, base on z = 0."""
    items = []
    spec = [((80, 50, 12), (0, 0, 6), (180, 60, 60)), ((12, 50, 50), (34, 0, 37), (60, 160, 60)),
            ((25, 20, 20), (-15, -10, 22), (60, 60, 200))]
    for i, (size, centre, col) in enumerate(spec):
        v, f = box_part(size, centre)
        items.append((Part(i, f"part_{i}", f"part_{i}", col), v, f, np.tile(col, (len(v), 1))))
    return TwinModel.merge(items, "bracket")


@pytest.fixture(scope="session")
def motor():
    return motor_like_model()


@pytest.fixture(scope="session")
def motor_sim(motor):
    with SceneSimulator(motor) as sim:
        yield sim


@pytest.fixture(scope="session")
def motor_renderer(motor):
    with create_renderer(motor) as r:
        yield r


@pytest.fixture(scope="session")
def motor_scene(motor_sim):
    cache = {}

    def get(seed: int, noise: float = 0.2, with_object: bool = True, distractors: int = 0):
        key = (seed, noise, with_object, distractors)
        if key not in cache:
            cache[key] = motor_sim.scene(seed, with_object, noise, distractors)
        return cache[key]

    return get
