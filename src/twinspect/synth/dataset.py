"""Synthetic inspection datasets of the axial-flux motor: scene plans, presets and the BOP + defects writer.

Layout::

    DIR/dataset_info.json  camera.json  models/{assembly.json, meshes/, models_info.json}
    DIR/scenes/NNNNNN/{rgb/, depth/, scene_camera.json, scene_gt.json, defects.json, scene_info.json}

A scene is one physical configuration (one produced anomaly, two for some logical scenes, or none) seen from
several camera waypoints on a hemisphere; every waypoint's world-to-camera pose is recorded with a hand-eye
error. Ground-truth masks come from the geometry: the defective and the nominal scene are both ray cast.
"""

from __future__ import annotations

import copy
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, cast

import numpy as np

from twinspect.core.pose import Pose
from twinspect.synth.camera import TWO_MP, VGA, Material, SceneMesh, SimScene, look_at
from twinspect.synth.motor import (
    CRACK_WIDTH_MM,
    WRONG_COLORS,
    MotorParams,
    PartGeometry,
    _arrays,
    add_blob,
    coil_pose,
    crack_depth_mm,
    cut_crack,
    motor_parts,
    write_motor_assembly,
)
from twinspect.synth.sensors import SensorConfig

if TYPE_CHECKING:
    from twinspect.annotations.schema import DefectAnnotation

__all__ = ["SynthConfig", "plan_scenes", "generate_dataset", "render_scene", "PRESETS", "DATASET_FORMAT"]

DATASET_FORMAT = "1.0"
STRUCTURAL = ("deformation", "crack")
LOGICAL = ("existence", "position", "type", "color")
PRESETS = ("small", "paper")


@dataclass(frozen=True)
class SynthConfig:
    preset: str = "small"
    seed: int = 0
    waypoints: int | None = None
    resolution: str = "vga"
    sensor: SensorConfig = field(default_factory=SensorConfig)
    hand_eye_mm: float = 0.5
    hand_eye_deg: float = 0.1
    distance_mm: tuple[float, float] | None = None  # camera distances; None = the sensor profile's
    elevation_deg: tuple[float, float] = (50.0, 75.0)
    placement_mm: float = 25.0
    n_distractors: tuple[int, int] = (2, 4)
    n_scenes: int | None = None

    @property
    def n_waypoints(self) -> int:
        return self.waypoints if self.waypoints is not None else (2 if self.preset == "small" else 5)

    @property
    def intrinsics(self):
        if self.resolution == "vga":
            return VGA
        if self.resolution == "2mp":
            return TWO_MP
        from twinspect.core.errors import TwinspectError

        raise TwinspectError(f"resolution must be 'vga' or '2mp', got {self.resolution!r}")


def _preset_kinds(preset: str, rng: np.random.Generator) -> list[list[tuple[str, float | None]]]:
    """The defect kinds of one pass over a preset's scenes (the paper preset's in a random order)."""
    from twinspect.core.errors import TwinspectError

    kinds: list[list[tuple[str, float | None]]]
    if preset == "small":
        kinds = [[("deformation", 1.0)], [("deformation", 4.0)], [("crack", 3.0)], [("crack", 10.0)],
                 [("existence", None)], [("position", None)], [("type", None)], [("color", None)], [], []]
    elif preset == "paper":
        kinds = cast("list[list[tuple[str, float | None]]]",
                     [[("deformation", 1.0)]] * 12 + [[("deformation", 4.0)]] * 12 + [[("crack", 3.0)]] * 12
                     + [[("crack", 10.0)]] * 12 + [[("existence", None)]] * 9 + [[("position", None)]] * 8
                     + [[("type", None)]] * 8 + [[("color", None)]] * 8
                     + [[("existence", None), ("color", None)], [("position", None), ("type", None)],
                        [("existence", None), ("position", None)], [("color", None), ("type", None)]]
                     + [[]] * 10)
        order = rng.permutation(len(kinds))
        kinds = [kinds[i] for i in order]
    else:
        raise TwinspectError(f"preset must be one of {PRESETS}, got {preset!r}")
    return kinds


def plan_scenes(preset: str, seed: int, n_coils: int = 12, n_scenes: int | None = None) -> list[dict]:
    """The defect plan of every scene: a list of ``{"scene_id", "defects": [{"category", "coil", ...}]}``.

    ``small``: one scene per defect kind and size (8) plus 2 defect-free. ``paper``: the paper's mix — 48
    structural and 37 logical anomaly scenes (4 of them with two logical defects: 41 logical annotations)
    plus 10 defect-free scenes.

    ``n_scenes`` (default: one pass, 10 or 95 scenes) makes more (or fewer) scenes: the preset's mix is repeated,
    each further pass drawn from its own seed, so the first pass is the plan without ``n_scenes`` and the
    same ``seed`` and ``n_scenes`` always give the same plan.
    """
    from twinspect.core.errors import TwinspectError

    if n_scenes is not None and n_scenes < 1:
        raise TwinspectError(f"n_scenes must be >= 1, got {n_scenes}")
    rng = np.random.default_rng([seed, 7919])
    scenes = _plan_pass(_preset_kinds(preset, rng), rng, n_coils, 0)
    while n_scenes is not None and len(scenes) < n_scenes:
        extra = np.random.default_rng([seed, 7919, len(scenes)])
        scenes += _plan_pass(_preset_kinds(preset, extra), extra, n_coils, len(scenes))
    return scenes if n_scenes is None else scenes[:n_scenes]


def _plan_pass(kinds: list[list[tuple[str, float | None]]], rng: np.random.Generator, n_coils: int,
               first_id: int) -> list[dict]:
    """One scene plan per entry of ``kinds``, numbered from ``first_id``: coils and defect parameters drawn."""
    scenes = []
    for sid, spec in enumerate(kinds, start=first_id):
        coils = rng.permutation(n_coils)
        defects, used = [], 0
        for cat, size in spec:
            d = {"category": cat, "coil": int(coils[used])}
            used += 1
            if cat == "deformation":
                d["volume_cm3"] = size
            elif cat == "crack":
                d["depth_mm"] = size
            elif cat == "position":
                if rng.random() < 0.5:
                    d["offset_mm"] = [float(rng.choice([-1, 1]) * rng.uniform(3.0, 5.0)),
                                      float(rng.choice([-1, 1]) * rng.uniform(3.0, 5.0))]
                    d["rotation_deg"] = 0.0
                else:
                    d["offset_mm"] = [0.0, 0.0]
                    d["rotation_deg"] = float(rng.choice([-1, 1]) * rng.uniform(12.0, 25.0))
            elif cat == "type":
                d["swapped_with"] = int(coils[used])
                used += 1
            elif cat == "color":
                d["color_rgb"] = list(WRONG_COLORS[int(rng.integers(len(WRONG_COLORS)))])
            defects.append(d)
        scenes.append({"scene_id": sid, "defects": defects})
    return scenes


def _defective_parts(plan: dict, p: MotorParams, rng: np.random.Generator):
    """Apply a scene's defects to the nominal parts; return (parts, per-defect measured attributes)."""
    parts = motor_parts(p)
    measured = []
    for d in plan["defects"]:
        i = d["coil"] + 1  # part index (0 = plate)
        cat = d["category"]
        m = {}
        if cat == "deformation":
            before = parts[i].solid.volume()
            parts[i] = add_blob(parts[i], p, d["coil"], d["volume_cm3"], rng)
            m["volume_cm3"] = (parts[i].solid.volume() - before) / 1000.0
        elif cat == "crack":
            nominal = parts[i].solid
            width = float(d.get("width_mm", CRACK_WIDTH_MM))
            parts[i], cutter = cut_crack(parts[i], p, d["coil"], d["depth_mm"], rng, width)
            m["depth_mm"] = crack_depth_mm(nominal, cutter)
            m["width_mm"] = width
            m["volume_cm3"] = (nominal.volume() - parts[i].solid.volume()) / 1000.0
        elif cat == "existence":
            parts[i] = PartGeometry(parts[i].name, parts[i].type, parts[i].color, None, parts[i].meta)
        elif cat == "position":
            from twinspect.synth.motor import _coil_solid, _transform

            T = coil_pose(p, d["coil"], offset_mm=d["offset_mm"], rotation_deg=d["rotation_deg"])
            parts[i] = PartGeometry(parts[i].name, parts[i].type, parts[i].color, _transform(_coil_solid(p), T),
                                    parts[i].meta)
            m["offset_mm"] = float(np.hypot(*d["offset_mm"]))
            m["rotation_deg"] = abs(d["rotation_deg"])
        elif cat == "type":
            j = d["swapped_with"] + 1
            a, b = parts[i], parts[j]  # identical geometry: the swap exchanges type and colour between slots
            parts[i] = PartGeometry(a.name, b.type, b.color, a.solid, a.meta)
            parts[j] = PartGeometry(b.name, a.type, a.color, b.solid, b.meta)
        elif cat == "color":
            parts[i] = PartGeometry(parts[i].name, parts[i].type, tuple(d["color_rgb"]), parts[i].solid, parts[i].meta)
        measured.append(m)
    return parts, measured


def _motor_meshes(parts, world_from_motor: Pose) -> list[SceneMesh]:
    out = []
    for idx, pg in enumerate(parts):
        if pg.solid is None or pg.solid.is_empty():
            continue
        v, f = _arrays(pg.solid)
        spec = (0.12, 20.0) if idx == 0 else (0.3, 40.0)
        out.append(SceneMesh(world_from_motor.apply(v), f, Material(tuple(pg.color), *spec), label=idx))
    return out


def _environment(rng: np.random.Generator, cfg: SynthConfig, motor_xy: np.ndarray) -> tuple[list[SceneMesh], list]:
    import trimesh

    table = trimesh.creation.box(extents=(900, 900, 20))
    tv = np.asarray(table.vertices) - [0, 0, 10]
    tcol = cast("tuple[int, int, int]", tuple(int(c) for c in rng.integers([120, 105, 80], [175, 155, 130])))
    meshes = [SceneMesh(tv, np.asarray(table.faces), Material(tcol, 0.05, 10.0, texture=True))]
    info = []
    n = int(rng.integers(cfg.n_distractors[0], cfg.n_distractors[1] + 1))
    for _ in range(n):
        r = rng.uniform(125, 210)
        a = rng.uniform(0, 2 * np.pi)
        c = motor_xy + r * np.array([np.cos(a), np.sin(a)])
        if rng.random() < 0.5:
            ext = rng.uniform(20, 55, 3)
            m = trimesh.creation.box(extents=ext)
            height = ext[2]
            kind = "box"
        else:
            height = rng.uniform(20, 70)
            m = trimesh.creation.cylinder(radius=rng.uniform(10, 25), height=height, sections=32)
            kind = "cylinder"
        yaw = rng.uniform(0, 2 * np.pi)
        Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        v = np.asarray(m.vertices) @ Rz.T + [c[0], c[1], height / 2]
        col = cast("tuple[int, int, int]", tuple(int(x) for x in rng.integers(30, 230, 3)))
        meshes.append(SceneMesh(v, np.asarray(m.faces), Material(col, 0.2, 25.0)))
        info.append({"kind": kind, "center_mm": [float(c[0]), float(c[1])], "height_mm": float(height)})
    return meshes, info


def _waypoints(rng: np.random.Generator, cfg: SynthConfig, n: int) -> list[Pose]:
    poses = []
    az0 = rng.uniform(0, 2 * np.pi)
    for k in range(n):
        az = az0 + 2 * np.pi * k / n + rng.uniform(-0.2, 0.2)
        el = np.deg2rad(rng.uniform(*cfg.elevation_deg))
        d = rng.uniform(*(cfg.distance_mm or cfg.sensor.distance_mm))
        eye = d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        target = np.array([rng.uniform(-8, 8), rng.uniform(-8, 8), 8.0])
        poses.append(look_at(eye, target))
    return poses


def _hand_eye_error(w2c: Pose, rng: np.random.Generator, mm: float, deg: float) -> Pose:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    tdir = rng.normal(size=3)
    tdir /= np.linalg.norm(tdir)
    err = Pose.from_rotvec(axis * np.deg2rad(deg), tdir * mm)
    return err @ w2c


def render_scene(root: str | os.PathLike[str], plan: dict, cfg: SynthConfig) -> dict:
    """Build, image and annotate one scene into ``root/scenes/NNNNNN``; return its summary."""
    from twinspect.annotations import build_annotation, new_defect_file, write_defects
    from twinspect.io.atomic import write_json
    from twinspect.io.bop import GTInstance, SceneCamera, write_scene_camera, write_scene_gt
    from twinspect.io.images import write_depth, write_rgb

    root = Path(root)
    sid = plan["scene_id"]
    rng = np.random.default_rng([cfg.seed, sid, 104729])
    p = MotorParams()
    intr = cfg.intrinsics
    yaw = rng.uniform(0, 2 * np.pi)
    xy = rng.uniform(-cfg.placement_mm, cfg.placement_mm, 2)
    world_from_motor = Pose(np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]),
                            np.array([xy[0], xy[1], 0.0]))
    env, distractors = _environment(rng, cfg, xy)
    parts, measured = _defective_parts(plan, p, rng)
    nominal = motor_parts(p)
    real = SimScene(env + _motor_meshes(parts, world_from_motor))
    ideal = SimScene(env + _motor_meshes(nominal, world_from_motor)) if plan["defects"] else real
    scene_dir = root / "scenes" / f"{sid:06d}"
    cams, gts, images = {}, {}, []
    anns: list[DefectAnnotation] = []
    for k, w2c in enumerate(_waypoints(rng, cfg, cfg.n_waypoints)):
        shot = real.shoot(w2c, intr, rng, cfg.sensor)
        write_rgb(scene_dir / "rgb" / f"{k:06d}.png", shot.rgb)
        write_depth(scene_dir / "depth" / f"{k:06d}.png", shot.depth_mm, cfg.sensor.depth_step_mm)
        recorded = _hand_eye_error(w2c, rng, cfg.hand_eye_mm, cfg.hand_eye_deg)
        cams[k] = SceneCamera(intr, cfg.sensor.depth_step_mm, recorded)
        gts[k] = [GTInstance(1, w2c @ world_from_motor)]
        images.append({"id": k, "file_name": f"rgb/{k:06d}.png", "width": intr.width, "height": intr.height,
                       "scene_id": sid, "im_id": k})
        if plan["defects"]:
            z_nom, lab_nom = ideal.geometry(w2c, intr)
            for d, m in zip(plan["defects"], measured, strict=True):
                mask, attrs, part = _gt_mask(d, m, shot, z_nom, lab_nom, nominal)
                if mask.sum() < 4:
                    continue  # not visible from this waypoint
                anns.append(build_annotation(mask, d["category"], annotation_id=len(anns) + 1, image_id=k,
                                             part=part, attributes=attrs))
    write_scene_camera(scene_dir / "scene_camera.json", cams)
    write_scene_gt(scene_dir / "scene_gt.json", gts)
    write_defects(scene_dir / "defects.json", new_defect_file(images, anns))
    info = {"scene_id": sid, "defects": [{**d, "measured": m} for d, m in zip(plan["defects"], measured, strict=True)],
            "world_from_motor": {"R": world_from_motor.R.reshape(-1).tolist(), "t_mm": world_from_motor.t_mm.tolist()},
            "distractors": distractors}
    write_json(scene_dir / "scene_info.json", info)
    return info


def _gt_mask(d: dict, measured: dict, shot, z_nom, lab_nom, nominal):
    i = d["coil"] + 1
    cat = d["category"]
    part = (i, nominal[i].name)
    attrs = {}
    eps = 0.5
    if cat == "deformation":
        mask = (shot.label == i) & (shot.z_mm < np.where(z_nom > 0, z_nom, np.inf) - eps)
        attrs = {"volume_cm3": round(measured["volume_cm3"], 4)}
    elif cat == "crack":
        mask = (lab_nom == i) & (shot.z_mm > z_nom + eps)
        attrs = {"depth_mm": round(measured["depth_mm"], 4), "volume_cm3": round(measured["volume_cm3"], 4)}
    elif cat == "existence":
        mask = lab_nom == i
    elif cat == "position":
        mask = (lab_nom == i) | (shot.label == i)
        attrs = {"offset_mm": round(measured["offset_mm"], 3), "rotation_deg": round(measured["rotation_deg"], 3)}
    elif cat == "type":
        j = d["swapped_with"] + 1
        mask = (lab_nom == i) | (lab_nom == j)
        attrs = {"swapped_with": nominal[j].name}
    else:  # color
        mask = shot.label == i
        attrs = {"expected_color_rgb": list(nominal[i].color), "observed_color_rgb": list(d["color_rgb"])}
    return mask, attrs, part


def _render_one(args):
    root, plan, cfg = args
    return render_scene(root, plan, cfg)


def generate_dataset(out: str | os.PathLike[str], cfg: SynthConfig, workers: int = 1, progress=None,
                     scene_ids: list[int] | None = None) -> dict:
    """Write a whole dataset; deterministic for ``cfg.seed`` (and ``cfg.n_scenes``) whatever ``workers``.
    Returns dataset_info."""
    from twinspect import __version__
    from twinspect.io.atomic import write_json
    from twinspect.io.bop import write_camera_json

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    intr = cfg.intrinsics
    plans = plan_scenes(cfg.preset, cfg.seed, n_scenes=cfg.n_scenes)
    if scene_ids is not None:
        plans = [pl for pl in plans if pl["scene_id"] in set(scene_ids)]
    write_motor_assembly(out / "models")
    write_camera_json(out / "camera.json", intr, cfg.sensor.depth_step_mm)
    params = asdict(cfg)
    info = {"format_version": DATASET_FORMAT, "units": {"length": "mm", "depth": "mm (x depth_scale)",
                                                          "angles": "deg", "volume": "cm3"},
            "generator": {"name": "twinspect.synth", "version": __version__, "parameters": params},
            "seed": cfg.seed, "preset": cfg.preset, "n_scenes": len(plans), "waypoints": cfg.n_waypoints,
            "model": "models/assembly.json", "obj_id": 1}
    jobs = [(out, pl, cfg) for pl in plans]
    done = 0
    if workers > 1:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
            for _ in ex.map(_render_one, jobs):
                done += 1
                if progress:
                    progress("scenes", done, len(jobs))
    else:
        for job in jobs:
            _render_one(job)
            done += 1
            if progress:
                progress("scenes", done, len(jobs))
    write_json(out / "dataset_info.json", copy.deepcopy(info))
    return info


def simulate_view(seed: int, cfg: SynthConfig | None = None, with_object: bool = True, defects: list | None = None):
    """One camera view of the (nominal, or ``defects``) motor on a table with distractors, for benchmarks.

    Returns
    -------
    frame : RGBDFrame
        Lit, noisy frame of the camera simulator.
    pose_gt : Pose or None
        Model-to-camera ground truth (None without the object).
    label : (H, W) int16
        Part index of the first hit (-1: table, distractor or nothing).
    world_to_camera : Pose
    """
    from twinspect.core.frame import RGBDFrame

    cfg = cfg or SynthConfig()
    rng = np.random.default_rng([cfg.seed, seed, 15485863])
    p = MotorParams()
    yaw = rng.uniform(0, 2 * np.pi)
    xy = rng.uniform(-cfg.placement_mm, cfg.placement_mm, 2)
    world_from_motor = Pose(np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]),
                            np.array([xy[0], xy[1], 0.0]))
    env, _ = _environment(rng, cfg, xy)
    parts = _defective_parts({"defects": defects or []}, p, rng)[0] if with_object else []
    scene = SimScene(env + (_motor_meshes(parts, world_from_motor) if with_object else []))
    w2c = _waypoints(rng, cfg, 1)[0]
    shot = scene.shoot(w2c, cfg.intrinsics, rng, cfg.sensor)
    frame = RGBDFrame(shot.rgb, shot.depth_mm, cfg.intrinsics)
    return frame, (w2c @ world_from_motor if with_object else None), shot.label, w2c
