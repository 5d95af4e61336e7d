import numpy as np
import pytest

from twinspect.core import Pose, PoseError
from twinspect.evaluate.pose_metrics import (
    add,
    adds,
    rotation_error_deg,
    rotation_error_frobenius,
    success_rates,
    summarize,
    translation_error_mm,
)


def rz(deg):
    return Pose.from_rotvec([0, 0, np.deg2rad(deg)], [0, 0, 0]).R


def test_identity_gives_zero(rng):
    pts = rng.normal(size=(100, 3)) * 50
    p = Pose(rz(30), [1, 2, 300])
    assert rotation_error_deg(p.R, p.R) == pytest.approx(0.0, abs=1e-6)
    assert rotation_error_frobenius(p.R, p.R) == pytest.approx(0.0, abs=1e-12)
    assert translation_error_mm(p.t_mm, p.t_mm) == 0.0
    assert add(p, p, pts) == pytest.approx(0.0, abs=1e-9)
    assert adds(p, p, pts) == pytest.approx(0.0, abs=1e-9)


def test_ninety_degrees_about_z():
    assert rotation_error_deg(rz(90), np.eye(3)) == pytest.approx(90.0)
    assert rotation_error_deg(np.eye(3), rz(90)) == pytest.approx(90.0)
    assert rotation_error_deg(rz(180), np.eye(3)) == pytest.approx(180.0)
    # ||Rz(theta) - I||_F = 2 sqrt(2) sin(theta / 2) = 2 at 90 deg
    assert rotation_error_frobenius(rz(90), np.eye(3)) == pytest.approx(2.0)
    assert rotation_error_frobenius(rz(10), np.eye(3)) == pytest.approx(2 * np.sqrt(2) * np.sin(np.deg2rad(5)))


def test_translation_and_add_known_values():
    pts = np.array([[10.0, 0, 0], [-10.0, 0, 0], [0, 10.0, 0], [0, -10.0, 0]])
    gt = Pose.identity()
    shifted = Pose(np.eye(3), [3.0, 4.0, 0.0])
    assert translation_error_mm(shifted.t_mm, gt.t_mm) == pytest.approx(5.0)
    assert add(shifted, gt, pts) == pytest.approx(5.0)
    # a 90 deg turn maps this 4-fold symmetric point set onto itself: ADD sees it, ADD-S does not
    turned = Pose(rz(90), [0, 0, 0])
    assert add(turned, gt, pts) == pytest.approx(10 * np.sqrt(2))
    assert adds(turned, gt, pts) == pytest.approx(0.0, abs=1e-9)


def test_success_rates():
    rates = success_rates([0.05, 0.2, 0.7, 3.0, float("nan")], [0.1, 0.25, 1.0, 5.0])
    assert rates == {0.1: 0.2, 0.25: 0.4, 1.0: 0.6, 5.0: 0.8}
    assert success_rates([], [1.0]) == {1.0: 0.0}
    s = summarize({"a": [1.0, 2.0, 6.0, float("nan")]})
    assert s["a"] == {"mean": 3.0, "median": 2.0}


def test_bad_input_raises():
    with pytest.raises(PoseError, match="3, 3"):
        rotation_error_deg(np.eye(4), np.eye(3))
    with pytest.raises(PoseError, match="3 values"):
        translation_error_mm([1, 2], [1, 2, 3])
    with pytest.raises(PoseError, match=r"\(n, 3\)"):
        add(Pose.identity(), Pose.identity(), np.zeros((0, 3)))
