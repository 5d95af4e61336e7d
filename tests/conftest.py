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


def _hypothesis_profiles() -> None:
    """Fuzz profiles: ``ci`` (default: a few hundred examples per format, derandomised, so every run tries the
    same inputs) and ``long`` (``TWINSPECT_FUZZ=long``: 5,000 per format, fresh random inputs each run)."""
    import os

    try:
        from hypothesis import HealthCheck, settings
    except ImportError:  # the dev extra brings it; without it only the fuzz tests cannot run
        return

    common = {"deadline": None, "database": None, "print_blob": True,
              "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large,
                                        HealthCheck.function_scoped_fixture]}
    settings.register_profile("ci", max_examples=300, derandomize=True, **common)
    settings.register_profile("long", max_examples=5000, **common)
    settings.load_profile(os.environ.get("TWINSPECT_FUZZ", "ci"))


_hypothesis_profiles()


@pytest.fixture(scope="session")
def small_inspected(tmp_path_factory):
    """A two-scene, two-view synthetic dataset and its predictions (``inspect --dataset``, no images); copy
    them before changing anything."""
    from twinspect.cad import load_assembly
    from twinspect.inspect import Inspector
    from twinspect.inspect.dataset import inspect_dataset
    from twinspect.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("small_inspected")
    ds, pred = root / "dataset", root / "pred"
    generate_dataset(ds, SynthConfig(preset="small", seed=5, waypoints=2), scene_ids=[4, 8])
    with Inspector(load_assembly(ds / "models" / "assembly.json")) as ins:
        inspect_dataset(ds, pred, ins, images=False)
    return ds, pred
