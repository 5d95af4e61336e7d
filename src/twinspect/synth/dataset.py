"""Synthetic inspection datasets of any assembly: presets, scenes and the BOP + defects writer.

Layout::

    DIR/dataset_info.json  camera.json  models/{assembly.json, meshes/, models_info.json}
    DIR/scenes/NNNNNN/{rgb/, depth/, scene_camera.json, scene_gt.json, defects.json, scene_info.json}

A scene is one physical configuration (one produced anomaly, two for some logical scenes, or none) seen from
several camera waypoints on a hemisphere; every waypoint's world-to-camera pose is recorded with a hand-eye
error. Ground-truth masks come from the geometry: the defective and the nominal scene are both ray cast. The
product is the built-in motor (no model given, or the motor example's ``assembly.json``) or any assembly file
(:mod:`twinspect.synth.product`); the scene layout is derived from it (:mod:`twinspect.synth.layout`).
"""

from __future__ import annotations

import copy
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from twinspect.core.pose import Pose
from twinspect.synth.camera import TWO_MP, VGA, Material, SceneMesh, SimScene
from twinspect.synth.layout import Layout, environment, waypoints
from twinspect.synth.motor import MotorParams
from twinspect.synth.plan import PRESETS, build_plan
from twinspect.synth.product import AssemblyProduct, MotorProduct, product_for, remember
from twinspect.synth.sensors import SensorConfig

if TYPE_CHECKING:
    from twinspect.annotations.schema import DefectAnnotation
    from twinspect.synth.parts import SynthPart

__all__ = ["SynthConfig", "plan_scenes", "generate_dataset", "render_scene", "PRESETS", "DATASET_FORMAT",
           "simulate_view", "open_product"]

DATASET_FORMAT = "1.0"
STRUCTURAL = ("deformation", "crack")
LOGICAL = ("existence", "position", "type", "color")


@dataclass(frozen=True)
class SynthConfig:
    preset: str = "small"
    seed: int = 0
    waypoints: int | None = None
    resolution: str = "vga"
    sensor: SensorConfig = field(default_factory=SensorConfig)
    hand_eye_mm: float = 0.5
    hand_eye_deg: float = 0.1
    distance_mm: tuple[float, float] | None = None  # camera distances; None = derived from the sensor and assembly
    elevation_deg: tuple[float, float] = (50.0, 75.0)
    placement_mm: float = 25.0  # for a 75 mm footprint radius; scaled with the assembly (Layout.scale)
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


def plan_scenes(preset: str, seed: int, n_coils: int = 12, n_scenes: int | None = None) -> list[dict]:
    """The motor's defect plan of every scene: ``[{"scene_id", "defects": [{"category", "coil", ..., "part"}]}]``.

    ``small``: one scene per defect kind and size (8) plus 2 defect-free. ``paper``: the paper's mix — 48
    structural and 37 logical anomaly scenes (4 of them with two logical defects: 41 logical annotations)
    plus 10 defect-free scenes; ``n_scenes`` repeats the mix (:func:`twinspect.synth.plan.build_plan`, which
    plans any assembly).
    """
    return build_plan(preset, seed, MotorProduct(MotorParams(n_coils=n_coils)), n_scenes)[0]


def _part_meshes(parts: list[SynthPart], world_from_model: Pose, base: int | None) -> list[SceneMesh]:
    out = []
    for idx, pg in enumerate(parts):
        if not pg.present:
            continue
        spec = (0.12, 20.0) if idx == base else (0.3, 40.0)  # the base matte, the parts glossier
        out.append(SceneMesh(world_from_model.apply(np.asarray(pg.vertices)), np.asarray(pg.faces),
                             Material(pg.color, *spec), label=idx))
    return out


def _hand_eye_error(w2c: Pose, rng: np.random.Generator, mm: float, deg: float) -> Pose:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    tdir = rng.normal(size=3)
    tdir /= np.linalg.norm(tdir)
    err = Pose.from_rotvec(axis * np.deg2rad(deg), tdir * mm)
    return err @ w2c


def _placement(rng: np.random.Generator, cfg: SynthConfig, layout: Layout) -> tuple[np.ndarray, Pose]:
    """The assembly's xy on the table and its model-to-world pose (a random yaw about the table normal)."""
    yaw = rng.uniform(0, 2 * np.pi)
    r = cfg.placement_mm * layout.scale
    xy = rng.uniform(-r, r, 2)
    on_table = Pose(np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]]),
                    np.array([xy[0], xy[1], 0.0]))
    if np.array_equal(layout.model_to_table.R, np.eye(3)) and not layout.model_to_table.t_mm.any():
        return xy, on_table
    return xy, on_table @ layout.model_to_table


def _motor_layout(cfg: SynthConfig) -> Layout:
    return Layout(distance_mm=cfg.distance_mm or cfg.sensor.distance_mm)


def render_scene(root: str | os.PathLike[str], plan: dict, cfg: SynthConfig,
                 product: MotorProduct | AssemblyProduct | None = None, layout: Layout | None = None) -> dict:
    """Build, image and annotate one scene into ``root/scenes/NNNNNN``; return its summary."""
    from twinspect.annotations import new_defect_file, write_defects
    from twinspect.io.atomic import write_json
    from twinspect.io.bop import GTInstance, SceneCamera, write_scene_camera, write_scene_gt
    from twinspect.io.images import write_depth, write_rgb

    product = product if product is not None else MotorProduct()
    layout = layout if layout is not None else _motor_layout(cfg)
    root = Path(root)
    sid = plan["scene_id"]
    rng = np.random.default_rng([cfg.seed, sid, 104729])
    intr = cfg.intrinsics
    xy, world_from_model = _placement(rng, cfg, layout)
    env, distractors = environment(rng, layout, cfg.n_distractors, xy)
    parts, measured = product.apply(plan["defects"], rng)
    nominal = product.nominal()
    real = SimScene(env + _part_meshes(parts, world_from_model, product.base))
    ideal = SimScene(env + _part_meshes(nominal, world_from_model, product.base)) if plan["defects"] else real
    scene_dir = root / "scenes" / f"{sid:06d}"
    cams, gts, images = {}, {}, []
    anns: list[DefectAnnotation] = []
    for k, w2c in enumerate(waypoints(rng, layout, cfg.elevation_deg, cfg.n_waypoints)):
        shot = real.shoot(w2c, intr, rng, cfg.sensor)
        write_rgb(scene_dir / "rgb" / f"{k:06d}.png", shot.rgb)
        write_depth(scene_dir / "depth" / f"{k:06d}.png", shot.depth_mm, cfg.sensor.depth_step_mm)
        recorded = _hand_eye_error(w2c, rng, cfg.hand_eye_mm, cfg.hand_eye_deg)
        cams[k] = SceneCamera(intr, cfg.sensor.depth_step_mm, recorded)
        gts[k] = [GTInstance(1, w2c @ world_from_model)]
        images.append({"id": k, "file_name": f"rgb/{k:06d}.png", "width": intr.width, "height": intr.height,
                       "scene_id": sid, "im_id": k})
        if plan["defects"]:
            anns += _annotations(plan, measured, shot, ideal.geometry(w2c, intr), nominal, k, len(anns))
    write_scene_camera(scene_dir / "scene_camera.json", cams)
    write_scene_gt(scene_dir / "scene_gt.json", gts)
    write_defects(scene_dir / "defects.json", new_defect_file(images, anns))
    pose_key = "world_from_motor" if isinstance(product, MotorProduct) else "world_from_model"
    info = {"scene_id": sid, "defects": [{**d, "measured": m} for d, m in zip(plan["defects"], measured, strict=True)],
            pose_key: {"R": world_from_model.R.reshape(-1).tolist(), "t_mm": world_from_model.t_mm.tolist()},
            "distractors": distractors}
    write_json(scene_dir / "scene_info.json", info)
    return info


def _annotations(plan: dict, measured: list[dict], shot, nominal_maps, nominal, image_id: int, n_before: int
                 ) -> list[DefectAnnotation]:
    from twinspect.annotations import build_annotation

    z_nom, lab_nom = nominal_maps
    out: list[DefectAnnotation] = []
    for d, m in zip(plan["defects"], measured, strict=True):
        mask, attrs, part = _gt_mask(d, m, shot, z_nom, lab_nom, nominal)
        if mask.sum() < 4:
            continue  # not visible from this waypoint
        out.append(build_annotation(mask, d["category"], annotation_id=n_before + len(out) + 1, image_id=image_id,
                                    part=part, attributes=attrs))
    return out


def _gt_mask(d: dict, measured: dict, shot, z_nom, lab_nom, nominal):
    i = d["part"]
    cat = d["category"]
    part = (i, nominal[i].name)
    attrs: dict[str, Any] = {}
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
        j = d["swapped_with_part"]
        mode = d.get("mode", "exchange")
        if mode == "exchange":  # same geometry in both slots: the nominal footprints
            mask = (lab_nom == i) | (lab_nom == j)
            attrs = {"swapped_with": nominal[j].name}
        elif mode == "trade":
            mask = (lab_nom == i) | (lab_nom == j) | (shot.label == i) | (shot.label == j)
            attrs = {"swapped_with": nominal[j].name}
        else:  # replace: only slot i holds the wrong part
            mask = (lab_nom == i) | (shot.label == i)
            attrs = {"replaced_by": nominal[j].name, "replaced_by_type": nominal[j].type}
    else:  # color
        mask = shot.label == i
        attrs = {"expected_color_rgb": list(nominal[i].color), "observed_color_rgb": list(d["color_rgb"])}
    return mask, attrs, part


def _render_one(args):
    root, plan, cfg, ref, layout = args
    return render_scene(root, plan, cfg, product_for(ref), layout)


def open_product(model: str | os.PathLike[str] | None) -> MotorProduct | AssemblyProduct:
    """The product of an assembly file: the motor for None or the motor example, else :class:`AssemblyProduct`."""
    from twinspect.synth.product import is_motor_example

    if model is None or is_motor_example(model):
        return MotorProduct()
    return AssemblyProduct(model)


def generate_dataset(out: str | os.PathLike[str], cfg: SynthConfig, workers: int = 1, progress=None,
                     scene_ids: list[int] | None = None, model: str | os.PathLike[str] | None = None,
                     executor: str = "local", address: str | None = None) -> dict:
    """Write a whole dataset; deterministic for ``cfg.seed`` (and ``cfg.n_scenes``) whatever ``workers``.
    Returns dataset_info.

    ``model``: an ``assembly.json`` (None: the built-in motor). Bad input raises a
    :class:`~twinspect.core.errors.TwinspectError` before anything is written; what the generator had to work
    around (a mesh that is not watertight, overlapping parts, a wrong ``symmetry_order``) is listed under
    ``notes`` in ``dataset_info.json``. ``executor`` ``ray`` renders the scenes on ``workers`` Ray workers (at
    ``address``, or a local Ray instance for the run; :mod:`twinspect.distributed`), ``local`` in ``workers``
    processes here: the same files either way.
    """
    from twinspect.distributed import check_executor

    check_executor(executor, workers)
    from twinspect.io.atomic import write_json
    from twinspect.io.bop import write_camera_json
    from twinspect.synth.describe import describe

    out = Path(out)
    product = open_product(model)
    intr = cfg.intrinsics
    layout, extra = describe(product, cfg, intr)
    plans, plan_notes = build_plan(cfg.preset, cfg.seed, product, cfg.n_scenes)
    if scene_ids is not None:
        plans = [pl for pl in plans if pl["scene_id"] in set(scene_ids)]
    out.mkdir(parents=True, exist_ok=True)
    product.write_models(out / "models")
    if isinstance(product, AssemblyProduct):
        _write_models_info(out / "models")
    write_camera_json(out / "camera.json", intr, cfg.sensor.depth_step_mm)
    info = _base_info(cfg, len(plans))
    info.update(extra)
    info["notes"] = extra["notes"] + plan_notes
    remember(product)
    jobs = [(out, pl, cfg, product.ref(), layout) for pl in plans]
    _run(jobs, workers, progress, executor, address)
    if executor == "ray":  # a worker killed mid-write (its scene then redone) left its temp file
        from twinspect.io.atomic import remove_stale_temp_files

        remove_stale_temp_files(out)
    write_json(out / "dataset_info.json", copy.deepcopy(info))
    return info


def _base_info(cfg: SynthConfig, n_scenes: int) -> dict:
    from twinspect import __version__

    return {"format_version": DATASET_FORMAT, "units": {"length": "mm", "depth": "mm (x depth_scale)",
                                                          "angles": "deg", "volume": "cm3"},
            "generator": {"name": "twinspect.synth", "version": __version__, "parameters": asdict(cfg)},
            "seed": cfg.seed, "preset": cfg.preset, "n_scenes": n_scenes, "waypoints": cfg.n_waypoints,
            "model": "models/assembly.json", "obj_id": 1}


def _write_models_info(models_dir: Path) -> None:
    from twinspect.cad import load_assembly
    from twinspect.io.bop import write_models_info

    model = load_assembly(models_dir / "assembly.json")
    lo, hi = (np.asarray(b, np.float64) for b in model.bounds_mm)
    write_models_info(models_dir / "models_info.json", {1: {
        "diameter": round(model.diameter_mm, 4), "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
        "size_x": float(hi[0] - lo[0]), "size_y": float(hi[1] - lo[1]), "size_z": float(hi[2] - lo[2])}})


def _render_job(_state: None, job: tuple) -> None:
    _render_one(job)


def _run(jobs: list, workers: int, progress, executor: str = "local", address: str | None = None) -> None:
    done = 0
    if executor == "ray":
        from twinspect.distributed import run_unordered

        for _ in run_unordered(list(enumerate(jobs)), _render_job, workers, None, address):
            done += 1
            if progress:
                progress("scenes", done, len(jobs))
    elif workers > 1:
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
    layout = _motor_layout(cfg)
    product = MotorProduct()
    xy, world_from_motor = _placement(rng, cfg, layout)
    env, _ = environment(rng, layout, cfg.n_distractors, xy)
    parts = product.apply(defects or [], rng)[0] if with_object else []
    scene = SimScene(env + (_part_meshes(parts, world_from_motor, 0) if with_object else []))
    w2c = waypoints(rng, layout, cfg.elevation_deg, 1)[0]
    shot = scene.shoot(w2c, cfg.intrinsics, rng, cfg.sensor)
    frame = RGBDFrame(shot.rgb, shot.depth_mm, cfg.intrinsics)
    return frame, (w2c @ world_from_motor if with_object else None), shot.label, w2c
