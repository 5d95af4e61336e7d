import numpy as np
import pytest

from twinspect.pose.placement import align_z, rotation_between


@pytest.mark.parametrize("b", [[0, 0, 1], [0, 0, -1], [1, 0, 0], [0.3, -0.4, 0.866]])
def test_rotation_between_maps_a_onto_b(b):
    rng = np.random.default_rng(0)
    a = rng.normal(size=3)
    a /= np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    for src in (a, b, -b):
        R = rotation_between(src, b)
        assert R @ src == pytest.approx(b, abs=1e-9)
        assert R.T @ R == pytest.approx(np.eye(3), abs=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
    assert align_z(np.array([0.0, 0.0, -1.0])) == pytest.approx(np.diag([1.0, -1.0, -1.0]))
