"""Synthetic data: datasets of any assembly (derived defects, layout), the motor and other examples, a simulated
RGB-D camera, test scenes."""

from twinspect.synth.camera import TWO_MP, VGA, Material, SceneMesh, SimScene, look_at
from twinspect.synth.dataset import PRESETS, SynthConfig, generate_dataset, plan_scenes, render_scene
from twinspect.synth.motor import COIL_COLORS, MotorParams, assemble, motor_parts, write_motor_assembly
from twinspect.synth.sensors import SENSOR_PROFILES, SensorConfig, sensor_profile

__all__ = [
    "COIL_COLORS",
    "PRESETS",
    "SENSOR_PROFILES",
    "TWO_MP",
    "VGA",
    "Material",
    "MotorParams",
    "SceneMesh",
    "SensorConfig",
    "SimScene",
    "SynthConfig",
    "assemble",
    "generate_dataset",
    "look_at",
    "motor_parts",
    "plan_scenes",
    "render_scene",
    "sensor_profile",
    "write_motor_assembly",
]
