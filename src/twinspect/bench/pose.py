"""Pose benchmark: ICP refinement from perturbed poses (the paper's Fig. 5) and initial pose from scratch.

The synthetic scenes are the axial-flux motor of :mod:`twinspect.synth` imaged by its camera simulator (ray cast,
lit, structured-light depth noise, dropouts, distractors): :class:`MotorSceneSimulator`. :class:`SceneSimulator`
(twin-rendered, Lambertian shading from depth normals) remains for arbitrary models in tests.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from twinspect.cad.model import Part, TwinModel
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.frame import RGBDFrame
from twinspect.core.pose import Pose
from twinspect.synth.motor import COIL_COLORS

__all__ = [
    "SyntheticScene",
    "SceneSimulator",
    "MotorSceneSimulator",
    "motor_like_model",
    "synthetic_scene",
    "perturb_pose",
    "bench_refine",
    "bench_initial",
    "plot_pose_bench",
    "ADD_THRESHOLDS_MM",
]

log = logging.getLogger(__name__)

ADD_THRESHOLDS_MM = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0)
VGA = CameraIntrinsics(fx=572.4114, fy=573.57043, cx=325.2611, cy=242.04899, width=640, height=480)



# --------------------------------------------------------------------------------------------- scene
def _box_part(size, centre, yaw: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    m = trimesh.creation.box(extents=size)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return np.asarray(m.vertices) @ R.T + np.asarray(centre, float), np.asarray(m.faces)


def motor_like_model(
    n_coils: int = 12,
    plate_radius_mm: float = 75.0,
    plate_height_mm: float = 8.0,
    coil_size_mm: tuple[float, float, float] = (24.0, 16.0, 14.0),
    coil_radius_mm: float = 55.0,
) -> TwinModel:
    """A motor-like assembly: a plate (z in [0, height], axis on z) and ``n_coils`` boxes of distinct colours.

    Coil ``i`` (radial x tangential x height ``coil_size_mm``) sits on the plate at azimuth ``i * 360 / n_coils``
    deg; the geometry is ``n_coils``-fold symmetric about the model z axis, the colours are not.
    """
    import trimesh

    plate = trimesh.creation.cylinder(radius=plate_radius_mm, height=plate_height_mm, sections=96)
    pv = np.asarray(plate.vertices) + [0.0, 0.0, plate_height_mm / 2]
    grey = (105, 110, 118)
    items = [(Part(0, "base_plate", "plate", grey), pv, np.asarray(plate.faces), np.tile(grey, (len(pv), 1)))]
    for i in range(n_coils):
        a = 2 * np.pi * i / n_coils
        centre = (coil_radius_mm * np.cos(a), coil_radius_mm * np.sin(a), plate_height_mm + coil_size_mm[2] / 2)
        v, f = _box_part(coil_size_mm, centre, a)
        col = COIL_COLORS[i % len(COIL_COLORS)]
        items.append((Part(i + 1, f"coil_{i:02d}", f"coil_{i:02d}", col), v, f, np.tile(col, (len(v), 1))))
    return TwinModel.merge(items, name="motor_like", symmetry_order=n_coils)


def _flat_model(vertices, faces, color, name: str) -> TwinModel:
    v = np.asarray(vertices, np.float32)
    return TwinModel(v, faces, np.tile(np.asarray(color, np.uint8), (len(v), 1)), np.zeros(len(faces), np.int16),
                     (Part(0, name, name, tuple(int(c) for c in color)),), name=name)


def table_model(half_mm: float = 1500.0, color=(150, 142, 128)) -> TwinModel:
    """A square table top at z = 0 (normal +z), ``2 * half_mm`` wide."""
    v = [[-half_mm, -half_mm, 0], [half_mm, -half_mm, 0], [half_mm, half_mm, 0], [-half_mm, half_mm, 0]]
    return _flat_model(v, np.array([[0, 1, 2], [0, 2, 3]]), color, "table")


def _distractor_model() -> TwinModel:
    v, f = _box_part((40.0, 30.0, 25.0), (0.0, 0.0, 12.5))
    return _flat_model(v, f, (70, 90, 160), "distractor")


def look_at(eye, target, roll_rad: float = 0.0) -> Pose:
    """World-to-camera pose of a camera at ``eye`` looking at ``target`` (world z up; OpenCV axes)."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0])
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    x, y = c * x + s * y, -s * x + c * y
    R = np.stack([x, y, z])
    return Pose(R, -R @ eye)


@dataclass(frozen=True, eq=False)
class SyntheticScene:
    """A simulated RGB-D view of the model on a table.

    Attributes
    ----------
    frame : RGBDFrame
        Shaded colour, noisy depth (mm).
    model : TwinModel
        The object.
    pose_gt : Pose or None
        Model-to-camera ground truth; None for a scene without the object.
    box : tuple of 4 int or None
        Box ``(x0, y0, x1, y1)`` (end exclusive) of the object's visible pixels; None without the object.
    visible_mask : (H, W) bool
        Pixels where the object is seen.
    table_to_camera : Pose
        The table frame (z up, top at z = 0) in the camera.
    """

    frame: RGBDFrame
    model: TwinModel
    pose_gt: Pose | None
    box: tuple[int, int, int, int] | None
    visible_mask: np.ndarray
    table_to_camera: Pose


class SceneSimulator:
    """Renders synthetic scenes of one model; holds the renderers (reuse one simulator for many scenes)."""

    def __init__(self, model: TwinModel | None = None, intrinsics: CameraIntrinsics = VGA,
                 backend: str = "moderngl") -> None:
        from twinspect.render import create_renderer

        self.model = model if model is not None else motor_like_model()
        self.intrinsics = intrinsics
        self._object = create_renderer(self.model, backend)
        self._table = create_renderer(table_model(), backend)
        self._distractor = create_renderer(_distractor_model(), backend)

    def close(self) -> None:
        for r in (self._object, self._table, self._distractor):
            r.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def scene(
        self,
        seed: int,
        with_object: bool = True,
        depth_noise_mm: float = 0.2,
        distractors: int = 0,
        tilt_deg: tuple[float, float] = (20.0, 35.0),
        height_mm: float = 450.0,
    ) -> SyntheticScene:
        """One scene: random placement and yaw of the object, random camera tilt/azimuth, seeded."""
        import cv2

        from twinspect.detect.geometry import depth_normals

        rng = np.random.default_rng(seed)
        intr = self.intrinsics
        yaw = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(yaw), np.sin(yaw)
        obj_to_table = Pose(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]), [*rng.uniform(-40, 40, 2), 0.0])
        centre = obj_to_table.apply(self.model.bounds_mm.mean(0)[None])[0]
        tilt, azim = np.deg2rad(rng.uniform(*tilt_deg)), rng.uniform(0, 2 * np.pi)
        target = centre + np.array([*rng.uniform(-15, 15, 2), 0.0])
        direction = np.array([np.sin(tilt) * np.cos(azim), np.sin(tilt) * np.sin(azim), np.cos(tilt)])
        eye = target + direction * height_mm / np.cos(tilt)
        table_to_cam = look_at(eye, target, rng.uniform(-0.25, 0.25))

        layers = [(self._table.render(table_to_cam, intr), -1)]
        for k in range(distractors):
            ang = rng.uniform(0, 2 * np.pi)
            rad = rng.uniform(130, 170)
            dpose = Pose.from_rotvec([0, 0, rng.uniform(0, np.pi)], [centre[0] + rad * np.cos(ang),
                                                                      centre[1] + rad * np.sin(ang), 0.0])
            layers.append((self._distractor.render(table_to_cam @ dpose, intr), -2 - k))
        pose_gt = None
        if with_object:
            pose_gt = table_to_cam @ obj_to_table
            layers.append((self._object.render(pose_gt, intr), 0))
        h, w = intr.shape
        depth = np.zeros((h, w), np.float32)
        albedo = np.zeros((h, w, 3), np.uint8)
        label = np.full((h, w), -1, np.int32)
        for r, lab in layers:
            closer = r.mask & ((depth == 0) | (r.depth_mm < depth))
            depth[closer] = r.depth_mm[closer]
            albedo[closer] = r.rgb[closer]
            label[closer] = lab
        _, normals, ok = depth_normals(depth, intr, (0, 0, w, h), max_jump_mm=50.0)
        light = np.array([-0.3, -0.5, -1.0])
        light /= np.linalg.norm(light)
        shade = np.where(ok, 0.35 + 0.65 * np.clip(normals @ light, 0, 1), 0.7)
        gain = np.array([1.0, 0.95, 0.85]) * rng.uniform(0.85, 1.1)
        rgb = albedo * shade[..., None] * gain + rng.normal(0, 2.0, (h, w, 3))
        rgb = cv2.GaussianBlur(np.clip(rgb, 0, 255).astype(np.float32), (3, 3), 0.6)
        noisy = depth + rng.normal(0, depth_noise_mm, depth.shape).astype(np.float32) * (depth > 0)
        frame = RGBDFrame(np.clip(rgb + 0.5, 0, 255).astype(np.uint8), noisy.astype(np.float32), intr)
        vis = label == 0
        box = None
        if vis.any():
            vs, us = np.nonzero(vis)
            box = (int(us.min()), int(vs.min()), int(us.max()) + 1, int(vs.max()) + 1)
        return SyntheticScene(frame, self.model, pose_gt, box, vis, table_to_cam)


class MotorSceneSimulator:
    """Views of the synthetic axial-flux motor from :mod:`twinspect.synth`'s camera simulator (not the twin)."""

    def __init__(self) -> None:
        from twinspect.synth.motor import assemble, motor_parts

        self.model = assemble(motor_parts())

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def scene(self, seed: int, with_object: bool = True, depth_noise_mm: float = 0.2, distractors: int = 2,
              **_) -> SyntheticScene:
        from twinspect.synth.camera import SensorConfig
        from twinspect.synth.dataset import SynthConfig, simulate_view

        n = (distractors, distractors)
        cfg = SynthConfig(seed=0, sensor=SensorConfig(sigma_mm=depth_noise_mm), n_distractors=n)
        frame, pose_gt, label, w2c = simulate_view(seed, cfg, with_object=with_object)
        vis = label >= 0
        box = None
        if vis.any():
            vs, us = np.nonzero(vis)
            box = (int(us.min()), int(vs.min()), int(us.max()) + 1, int(vs.max()) + 1)
        return SyntheticScene(frame, self.model, pose_gt, box, vis, w2c)


def synthetic_scene(seed: int, with_object: bool = True, depth_noise_mm: float = 0.2, distractors: int = 0,
                    simulator=None) -> SyntheticScene:
    """A synthetic motor scene for ``seed`` (see :class:`MotorSceneSimulator`); pass a simulator to reuse it."""
    sim = simulator if simulator is not None else MotorSceneSimulator()
    return sim.scene(seed, with_object, depth_noise_mm, distractors)


# --------------------------------------------------------------------------------------------- LM-O
LMO_RELATIVE = Path("shared") / "data" / "lmo"


def find_lmo(root: str | Path | None = None) -> Path | None:
    """The LM-O folder (``camera.json``, ``models/``, ``test/000002``): ``root`` or ``../shared/data/lmo``."""
    cands = [Path(root)] if root is not None else [Path.cwd().parent / LMO_RELATIVE,
                                                   Path(__file__).resolve().parents[4] / LMO_RELATIVE]
    for c in cands:
        if (c / "camera.json").is_file():
            return c
    return None


def lmo_scene(root: str | Path | None = None, obj_id: int = 5, scene_id: int = 2, im_id: int = 3):
    """The real LM-O frame with one object: ``(frame, model, pose_gt, box)`` (box = BOP ``bbox_visib``).

    Raises
    ------
    DataFormatError
        When the data is not found.
    """
    from twinspect.cad.loaders import load_mesh
    from twinspect.core.errors import DataFormatError
    from twinspect.io.atomic import read_json
    from twinspect.io.bop import load_bop_frame

    path = find_lmo(root)
    if path is None:
        raise DataFormatError(f"LM-O data not found (looked for {root or '../shared/data/lmo'}/camera.json)")
    scene_dir = path / "test" / f"{scene_id:06d}"
    frame, gts, _ = load_bop_frame(scene_dir, im_id, path / "camera.json")
    idx = [g.obj_id for g in gts].index(obj_id) if obj_id in [g.obj_id for g in gts] else None
    if idx is None:
        raise DataFormatError(f"{scene_dir}: image {im_id} has no instance of object {obj_id}")
    model = load_mesh(path / "models" / f"obj_{obj_id:06d}.ply", unit="mm", name=f"lmo_obj_{obj_id:02d}")
    info_path = scene_dir / "scene_gt_info.json"
    box = None
    if info_path.is_file():
        x, y, w, h = read_json(info_path)[str(im_id)][idx]["bbox_visib"]
        box = (int(x), int(y), int(x + w), int(y + h))
    return frame, model, gts[idx].pose, box


def lmo_icp_config():
    """ICP scales for the Kinect-v1 depth of LM-O (objects at ~1 m: 1.7 mm pixels, ~3 mm depth steps)."""
    from twinspect.pose.refine import ICPConfig, ICPScale

    return ICPConfig(scales=(ICPScale(6.0, 25.0, 12), ICPScale(3.0, 10.0, 8, projective=True),
                             ICPScale(2.0, 5.0, 8, projective=True)), check_tolerance_mm=12.0)


# --------------------------------------------------------------------------------------------- benchmark
def perturb_pose(pose: Pose, max_rot_deg: float, max_trans_mm: float, rng: np.random.Generator) -> Pose:
    """``pose`` rotated about the model origin by a random axis and an angle uniform in [0, max_rot_deg], and
    translated along a random direction by a length uniform in [0, max_trans_mm]."""
    from scipy.spatial.transform import Rotation

    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    Rd = Rotation.from_rotvec(axis * np.deg2rad(rng.uniform(0.0, max_rot_deg))).as_matrix()
    return Pose(Rd @ pose.R, pose.t_mm + direction * rng.uniform(0.0, max_trans_mm))


def _stats(values) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if not len(a):
        return {"mean": float("nan"), "median": float("nan"), "p90": float("nan")}
    return {"mean": float(a.mean()), "median": float(np.median(a)), "p90": float(np.percentile(a, 90))}


def bench_refine(
    scene: str = "synthetic",
    trials: int = 1000,
    max_rot_deg: float = 10.0,
    max_trans_mm: float = 10.0,
    frames: int = 10,
    seed: int = 0,
    config=None,
    lmo_root: str | Path | None = None,
    resolve_symmetry: bool = False,
    progress=None,
) -> dict:
    """Refine ``trials`` perturbed ground-truth poses by ICP; success rates at ADD thresholds (paper Fig. 5).

    Parameters
    ----------
    scene : {"synthetic", "lmo"}
        ``synthetic``: ``frames`` motor scenes (:func:`synthetic_scene`, seeds ``seed..seed+frames-1``), trials
        spread over them; ``lmo``: the can (obj 5) of LM-O scene 2 image 3 with its real depth.
    config : ICPConfig, optional
        Default: ``ICPConfig()`` for synthetic, :func:`lmo_icp_config` for LM-O.
    resolve_symmetry : bool
        Sets ``ICPConfig.resolve_symmetry`` (colour check of the neighbouring symmetric twins).
    progress : callable, optional
        ``progress(label, done, total)``.

    Returns
    -------
    dict
        JSON-ready report; ``samples`` holds the per-trial ADD before/after (mm) for the histogram.
    """
    from dataclasses import asdict, replace

    from twinspect.evaluate.pose_metrics import (
        add,
        rotation_error_deg,
        rotation_error_frobenius,
        success_rates,
        translation_error_mm,
    )
    from twinspect.pose.refine import ICPConfig, refine_pose
    from twinspect.pose.scores import rot_z
    from twinspect.render import create_renderer

    if scene not in ("synthetic", "lmo"):
        raise ValueError(f"scene must be 'synthetic' or 'lmo', got {scene!r}")
    rng = np.random.default_rng(seed)
    if scene == "synthetic":
        with MotorSceneSimulator() as sim:
            model = sim.model
            scenes = [sim.scene(seed + i) for i in range(max(frames, 1))]
        items = [(s.frame, s.pose_gt, s.box) for s in scenes]
        config = config or ICPConfig()
    else:
        frame, model, gt, box = lmo_scene(lmo_root)
        items = [(frame, gt, box)]
        config = config or lmo_icp_config()
    if resolve_symmetry:
        config = replace(config, resolve_symmetry=True)
    points = model.sample_points(4000, seed=0)
    n_sym = max(int(model.symmetry_order), 1)
    twins = [rot_z(k * 360.0 / n_sym) for k in range(n_sym)]
    rows = []
    with create_renderer(model) as renderer:
        for i in range(trials):
            frame, gt, box = items[i % len(items)]
            init = perturb_pose(gt, max_rot_deg, max_trans_mm, rng)
            res = refine_pose(frame, model, renderer, init, box=box, config=config)
            est = res.estimate
            rows.append((
                add(init, gt, points), add(est, gt, points),
                rotation_error_deg(init.R, gt.R), rotation_error_deg(est.R, gt.R),
                rotation_error_frobenius(init.R, gt.R), rotation_error_frobenius(est.R, gt.R),
                translation_error_mm(init.t_mm, gt.t_mm), translation_error_mm(est.t_mm, gt.t_mm),
                res.time_ms, min(add(est, Pose(gt.R @ T, gt.t_mm), points) for T in twins),
                res.failed, _reason_code(res.reason),
            ))
            if progress is not None:
                progress("refine", i + 1, trials)
    a = np.array([r[:10] for r in rows], dtype=np.float64).reshape(-1, 10)
    failed = np.array([r[10] for r in rows], bool)
    reasons: dict[str, int] = {}
    for r in rows:
        if r[10]:
            reasons[r[11]] = reasons.get(r[11], 0) + 1
    add_after_ok = np.where(failed, np.nan, a[:, 1])
    return {
        "benchmark": "pose_refine",
        "scene": scene,
        "model": model.name,
        "diameter_mm": model.diameter_mm,
        "trials": trials,
        "frames": len(items),
        "max_rot_deg": max_rot_deg,
        "max_trans_mm": max_trans_mm,
        "seed": seed,
        "thresholds_mm": list(ADD_THRESHOLDS_MM),
        "success_before": success_rates(a[:, 0], ADD_THRESHOLDS_MM),
        "success_after": success_rates(add_after_ok, ADD_THRESHOLDS_MM),
        # ADD up to the model's symmetry (min over its symmetric twins): geometry right, maybe the wrong coil
        "success_after_symmetric": success_rates(np.where(failed, np.nan, a[:, 9]), ADD_THRESHOLDS_MM),
        "symmetry_order": n_sym,
        "resolve_symmetry": bool(config.resolve_symmetry),
        "add_mm": {"before": _stats(a[:, 0]), "after": _stats(a[:, 1])},
        "rotation_error_deg": {"before": _stats(a[:, 2]), "after": _stats(a[:, 3])},
        "rotation_error_frobenius": {"before": _stats(a[:, 4]), "after": _stats(a[:, 5])},
        "translation_error_mm": {"before": _stats(a[:, 6]), "after": _stats(a[:, 7])},
        "refine_ms": _stats(a[:, 8]),
        "failed_fraction": float(failed.mean()) if len(failed) else 0.0,
        "failure_reasons": reasons,
        "icp_config": asdict(config),
        "samples": {"add_before_mm": np.round(a[:, 0], 5).tolist(), "add_after_mm": np.round(a[:, 1], 5).tolist()},
    }


def _reason_code(reason: str) -> str:
    """A short category of a refinement failure reason (for counting)."""
    for key, code in (("view", "left_view"), ("too few visible", "no_source"), ("fitness", "low_fitness"),
                      ("RMSE", "high_rmse"), ("not visible", "not_visible"), ("behind", "free_space_violation"),
                      ("agree", "low_support")):
        if key in reason:
            return code
    return "other" if reason else ""


def bench_initial(frames: int = 20, seed: int = 0, config=None, depth_noise_mm: float = 0.2, distractors: int = 2,
                  progress=None) -> dict:
    """Initial pose from scratch (plane detector + :func:`estimate_initial_pose`) on ``frames`` synthetic scenes.

    Success = not failed and ADD < 10 % of the diameter; ``success_symmetric`` also accepts a pose off by a
    multiple of 360 / symmetry_order about the model z axis (geometry right, coil wrong).
    """
    from twinspect.detect.plane import PlaneDetector
    from twinspect.evaluate.pose_metrics import add
    from twinspect.pose.initial import InitialPoseConfig, estimate_initial_pose
    from twinspect.pose.scores import rot_z as _rot_z
    from twinspect.render import create_renderer

    config = config or InitialPoseConfig()
    sim = MotorSceneSimulator()
    model = sim.model
    points = model.sample_points(4000, seed=0)
    limit = 0.1 * model.diameter_mm
    n = max(int(model.symmetry_order), 1)
    rows = []
    with sim, create_renderer(model) as renderer:
        detector = PlaneDetector(model)
        for i in range(frames):
            sc = sim.scene(seed + 1000 + i, depth_noise_mm=depth_noise_mm, distractors=distractors)
            t0 = time.perf_counter()
            dets = detector.detect(sc.frame)
            res = estimate_initial_pose(sc.frame, model, renderer, dets[0] if dets else None, config)
            dt = time.perf_counter() - t0
            if res.failed:
                rows.append((np.nan, np.nan, dt, res.method, res.reason))
            else:
                e = add(res.pose, sc.pose_gt, points)
                esym = min(add(Pose(sc.pose_gt.R @ _rot_z(k * 360.0 / n), sc.pose_gt.t_mm), res.pose, points)
                           for k in range(n))
                rows.append((e, esym, dt, res.method, ""))
            if progress is not None:
                progress("initial pose", i + 1, frames)
    e = np.array([r[0] for r in rows], np.float64)
    es = np.array([r[1] for r in rows], np.float64)
    t = np.array([r[2] for r in rows], np.float64)
    methods: dict[str, int] = {}
    for r in rows:
        methods[r[3] or "failed"] = methods.get(r[3] or "failed", 0) + 1
    return {
        "benchmark": "pose_initial",
        "scene": "synthetic",
        "model": model.name,
        "diameter_mm": model.diameter_mm,
        "frames": frames,
        "seed": seed,
        "success_threshold_mm": limit,
        "success": float(np.mean(np.nan_to_num(e, nan=np.inf) < limit)),
        "success_symmetric": float(np.mean(np.nan_to_num(es, nan=np.inf) < limit)),
        "failed_fraction": float(np.mean(np.isnan(e))),
        "add_mm": _stats(e),
        "seconds_per_frame": _stats(t),
        "methods": methods,
        "failure_reasons": [r[4] for r in rows if r[4]],
        "samples": {"add_mm": np.round(e, 4).tolist()},
    }


def plot_pose_bench(report: dict, path: str | Path) -> Path:
    """Histogram PNG of the ADD before/after refinement (log-spaced bins, thresholds marked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    s = report["samples"]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    if "add_before_mm" in s:
        before, after = np.asarray(s["add_before_mm"]), np.asarray(s["add_after_mm"])
        lo = max(min(before.min(), after.min()), 1e-3)
        bins = np.logspace(np.log10(lo), np.log10(max(before.max(), after.max(), 10 * lo)), 50)
        ax.hist(before, bins=bins, alpha=0.6, label="before ICP (perturbed)", color="tab:red")
        ax.hist(after, bins=bins, alpha=0.7, label="after ICP", color="tab:green")
        for th in report["thresholds_mm"]:
            ax.axvline(th, color="grey", lw=0.6, ls="--")
        ax.set_title(f"pose refinement, {report['scene']}: {report['trials']} trials, "
                     f"0-{report['max_rot_deg']:g} deg / 0-{report['max_trans_mm']:g} mm")
    else:
        e = np.asarray(s["add_mm"], np.float64)
        e = e[np.isfinite(e)]
        bins = np.logspace(np.log10(max(e.min(), 1e-3)), np.log10(max(e.max(), 1.0)), 30) if len(e) else 10
        ax.hist(e, bins=bins, color="tab:green", label="initial pose from scratch")
        ax.axvline(report["success_threshold_mm"], color="grey", ls="--", label="10 % of diameter")
        ax.set_title(f"initial pose, {report['frames']} synthetic frames")
    ax.set_xscale("log")
    ax.set_xlabel("ADD (mm)")
    ax.set_ylabel("count")
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
