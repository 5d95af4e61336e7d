"""Fixtures for detector tests: the synthetic scenes of tests/pose."""

from tests.pose.conftest import bracket_model, motor, motor_renderer, motor_scene, motor_sim  # noqa: F401
