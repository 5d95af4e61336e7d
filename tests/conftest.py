"""Shared fixtures: tiny synthetic scenes, seeded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from twinspect.cad.model import Part, TwinModel
from twinspect.core import CameraIntrinsics

SHARED_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
LMO = SHARED_DATA / "lmo"


def requires_lmo():
    return pytest.mark.skipif(
        not (LMO / "camera.json").is_file(), reason=f"real LM-O data not found at {LMO.resolve()} (../shared/data/lmo)"
    )


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def small_camera():
    return CameraIntrinsics(fx=80.0, fy=80.0, cx=31.5, cy=23.5, width=64, height=48)


@pytest.fixture
def vga_camera():
    return CameraIntrinsics(fx=572.4114, fy=573.57043, cx=325.2611, cy=242.04899, width=640, height=480)


def box_model(size=(50.0, 50.0, 50.0), color=(200, 100, 50), name="cube") -> TwinModel:
    import trimesh

    m = trimesh.creation.box(extents=size)
    return TwinModel(
        m.vertices, m.faces, np.tile(np.array(color, np.uint8), (len(m.vertices), 1)),
        np.zeros(len(m.faces), np.int16), (Part(0, name, name, tuple(color)),), name=name,
    )


@pytest.fixture
def cube():
    return box_model()
