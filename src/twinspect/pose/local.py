"""Local best-fit of single parts after the global fit (what metrology software calls a local best-fit).

The global pose aligns the assembly as a whole; a part that sits a little off its CAD place (inside its
tolerance, or beyond it) would leave depth deviations along its edges. Each part with a declared
:class:`~twinspect.cad.Tolerance` is refined on its own visible surface within a bounded search, and its measured
displacement and rotation say whether it is in place (``ok``, offset reported) or not (``position``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from twinspect.cad.model import Tolerance, TwinModel
from twinspect.cad.symmetry import reduce_spin
from twinspect.core.camera import CameraIntrinsics
from twinspect.core.config import check_fractions, check_ints, check_positive
from twinspect.core.errors import TwinspectError
from twinspect.core.frame import RGBDFrame
from twinspect.core.geometry import backproject, backproject_pixels, grow_box, moved_pixels
from twinspect.core.pose import Pose
from twinspect.core.stats import median
from twinspect.pose.cloud import ICPTarget, prepare_target, stride_for, visible_source
from twinspect.pose.icp import ICPScale, Source, correspond, fit_stats, icp_numpy, residuals, rodrigues
from twinspect.pose.settings import ICPConfig
from twinspect.render.base import Render
from twinspect.sensor.model import SensorModel

__all__ = ["LocalFitConfig", "LocalFit", "fit_parts_locally", "refit_part", "part_reach_mm", "search_refitter"]


@dataclass(frozen=True)
class LocalFitConfig:
    """Settings of :func:`fit_parts_locally`.

    Attributes
    ----------
    search_factor : float
        The search is bounded to this many times the part's tolerance (displacement and rotation): far enough to
        measure a part off by twice its tolerance, not so far that it slides onto a neighbour.
    iterations : int
        Gauss-Newton iterations per scale (two scales: the search radius, then a third of it).
    min_fitness : float
        Fewest of the part's visible points with a depth match for the fit to count, counted over the points the
        sensor sees unmixed (farther than its edge band, ``SensorModel.bleed_px``, from the twin's depth edges,
        where there are ``min_points`` of them): a Kinect-class band of 3-4 px covers half a 20 px part, and its
        depth there is no surface at all.
    min_points : int
        Parts with fewer visible surface samples are not refined.
    max_points : int
        Budget of surface samples per part.
    max_incidence_deg : float
        Surface samples seen up to this incidence are used (more than the global fit's: a part's side walls,
        steep to the camera, are what holds its displacement along a flat top).
    """

    search_factor: float = 3.0
    iterations: int = 15
    min_fitness: float = 0.5
    min_points: int = 30
    max_points: int = 800
    max_incidence_deg: float = 85.0

    def __post_init__(self) -> None:
        check_positive(self, "search_factor", "max_incidence_deg")
        check_fractions(self, "min_fitness")
        check_ints(self, "iterations", "min_points", "max_points", minimum=1)


@dataclass(frozen=True, eq=False)
class LocalFit:
    """The local best-fit of one part.

    Attributes
    ----------
    part : int
        Part index.
    ok : bool
        The fit found the part's surface (enough matched points, inside the search bounds); ``reason`` otherwise.
    delta : (4, 4) ndarray
        Model-frame rigid transform that moves the part from its CAD place to where it is seen.
    offset_mm, rotation_deg : float
        Displacement of the part's visible centroid and its rotation.
    fitness, rmse_mm : float
        Matched fraction and point-to-plane RMSE of the part's points at the fitted pose.
    within : bool
        ``ok`` and not proven outside the part's tolerance: offset and rotation at most the tolerance plus the
        measurement's uncertainty (a guard band as ISO 14253-1's decision rule for proving non-conformance).
    tolerance_mm, tolerance_deg : float
        The part's tolerance.
    reason : str
    camera_delta : (4, 4) ndarray or None
        The same motion in the camera frame (``pose @ delta @ pose^-1``): where a point of the part seen at its
        CAD place is seen now (None when the fit failed).
    uncertainty_mm, uncertainty_deg : float
        The guard band: the smallest offset the frame resolves at the part's range (one pixel's footprint, plus
        the sensor's edge bleeding; :func:`~twinspect.sensor.model.detection_limits`), and the turn that moves
        the rim of the part's visible surface (its farthest point from the centre) by as much.
    """

    part: int
    ok: bool
    delta: np.ndarray
    offset_mm: float
    rotation_deg: float
    fitness: float
    rmse_mm: float
    within: bool
    tolerance_mm: float
    tolerance_deg: float
    reason: str = ""
    camera_delta: np.ndarray | None = None
    uncertainty_mm: float = 0.0
    uncertainty_deg: float = 0.0

    @property
    def conforms(self) -> bool:
        """``ok`` and inside the bare tolerance (no guard band): a part the twin is moved to where it is seen."""
        return self.ok and self.offset_mm <= self.tolerance_mm and self.rotation_deg <= self.tolerance_deg

    def describe(self, name: str) -> str:
        """One line in words, e.g. ``coil_08 is 6.5 mm from its place (tolerance 2 mm)``."""
        if not self.ok:
            return f"{name}: no local fit ({self.reason})"
        return (f"{name} is {self.offset_mm:.1f} mm / {self.rotation_deg:.1f} deg from its place (tolerance "
                f"{self.tolerance_mm:g} mm / {self.tolerance_deg:g} deg, measured to {self.uncertainty_mm:.1f} mm / "
                f"{self.uncertainty_deg:.1f} deg)")


def _angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def _residual_spread(src: Source, R: np.ndarray, t: np.ndarray, target: ICPTarget, scale: ICPScale,
                     cfg: ICPConfig) -> float:
    """Robust standard deviation (1.4826 MAD) of the point-to-plane residuals at ``scale``, mm (inf: none)."""
    pp, ns, q, nt = correspond(src, R, t, target, scale, float(np.cos(np.deg2rad(cfg.max_normal_angle_deg))))
    if len(pp) < 6:
        return math.inf
    r, _ = residuals(pp, ns, q, nt, cfg.plane)
    return 1.4826 * float(median(np.abs(r - median(r))))


def refit_part(frame: RGBDFrame, model: TwinModel, render: Render, pose: Pose, p: int, sensor: SensorModel,
               icp: ICPConfig | None = None, config: LocalFitConfig | None = None,
               tolerance: Tolerance | None = None, start: np.ndarray | None = None,
               start_fitness: float | None = None) -> LocalFit | None:
    """The local best-fit of one part (:func:`fit_parts_locally`), with ``tolerance`` (else its own) bounding the
    search; None when the part has neither or is not in view. ``start``: a (4, 4) model-frame motion of the part
    the fit starts from (its CAD place when None); offsets are measured from the CAD place either way.
    ``start_fitness``: None (no fit) unless the part matches at least that share of the depth where it starts."""
    tol = tolerance or model.parts[p].tolerance
    if tol is None:
        return None
    return _fit_one(frame, model, render, pose, p, sensor, icp or ICPConfig(), config or LocalFitConfig(), tol,
                    start, start_fitness)


def _fit_one(frame: RGBDFrame, model: TwinModel, render: Render, pose: Pose, p: int, sensor: SensorModel,
             icp: ICPConfig, config: LocalFitConfig, tol: Tolerance, start: np.ndarray | None = None,
             start_fitness: float | None = None) -> LocalFit | None:
    intr = frame.intrinsics
    mine = render.part_id == p
    ys, xs = np.nonzero(mine)
    if len(ys) < config.min_points:
        return None
    depth_p = np.where(mine, render.depth_mm, np.float32(0))
    z = float(median(depth_p[mine]))
    search_mm = config.search_factor * tol.position_mm
    search_deg = config.search_factor * tol.rotation_deg
    box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
    src = visible_source(depth_p, intr, pose, grow_box(box, 1, intr.shape), stride_for(1.0, intr, z),
                         max(icp.max_incidence_deg, config.max_incidence_deg), config.max_points)
    eye = np.eye(4)
    if len(src[0]) < config.min_points:
        return LocalFit(p, False, eye, 0.0, 0.0, 0.0, math.inf, False, tol.position_mm, tol.rotation_deg,
                        f"{len(src[0])} visible surface samples")
    margin = int(math.ceil(search_mm * math.sqrt(intr.fx * intr.fy) / z)) + 2
    zr = depth_p[mine]
    try:
        target = prepare_target(frame, grow_box(box, margin, intr.shape),
                                (float(zr.min()) - search_mm, float(zr.max()) + search_mm), max_target_points=6000)
    except TwinspectError as exc:
        return LocalFit(p, False, eye, 0.0, 0.0, 0.0, math.inf, False, tol.position_mm, tol.rotation_deg, str(exc))
    floor = icp.sensor_corr_factor * (sensor.noise_at(z) + sensor.step_at(z))
    scales = (ICPScale(1.0, max(search_mm, floor), config.iterations),
              ICPScale(1.0, max(search_mm / 3.0, floor), config.iterations))
    cfg = replace(icp, scales=scales)
    first = pose if start is None else Pose.from_matrix(pose.matrix @ start)
    R, t = first.R.copy(), first.t_mm.copy()
    counted = _unmixed(src, pose, intr, render, sensor.bleed_px, config.min_points)  # the samples fitness counts
    if start_fitness is not None and fit_stats(counted, R, t, target, scales[-1], cfg)[0] < start_fitness:
        return None
    for scale in scales:
        R, t, _, _ = icp_numpy(src, R, t, target, scale, cfg)
    # last, a kernel as wide as the part's own residual spread: a defect on the part (a dent, a blob) stands out
    # of it by more and does not pull the fit
    spread = _residual_spread(src, R, t, target, scales[-1], cfg)
    final = ICPScale(1.0, max(3.0 * spread, 3.0 * sensor.noise_at(z), 1.0), config.iterations)
    cfg = replace(icp, scales=(*scales, final))
    R, t, _, _ = icp_numpy(src, R, t, target, final, cfg)
    fitness, rmse = fit_stats(counted, R, t, target, scales[-1], cfg)
    delta = (pose.inverse() @ Pose(R, t)).matrix
    centre = src[0].mean(0)
    # a turn about the part's own axis of symmetry (a bolt, a bearing) puts its surface where it was: not counted
    seen = reduce_spin(delta, model.part_spins[p])
    offset = float(np.linalg.norm(seen[:3, :3] @ centre + seen[:3, 3] - centre))
    rotation = _angle_deg(seen[:3, :3])
    reason = ""
    if fitness < config.min_fitness:
        reason = f"only {fitness:.0%} of its visible surface matches the depth"
    elif offset > search_mm or rotation > search_deg:
        reason = f"the fit left the search bounds ({offset:.1f} mm, {rotation:.1f} deg)"
    ok = not reason
    # the guard band: what the frame resolves at the part's range, as a shift and as a turn of the visible
    # surface's rim
    u_mm = (1.0 + float(sensor.bleed_px)) * z / math.sqrt(intr.fx * intr.fy)
    rim = float(np.sqrt(np.max(np.sum((src[0] - centre) ** 2, axis=1))))
    u_deg = math.degrees(math.atan2(u_mm, max(rim, 1e-9)))
    within = ok and offset <= tol.position_mm + u_mm and rotation <= tol.rotation_deg + u_deg
    return LocalFit(p, ok, delta if ok else eye, offset, rotation, fitness, rmse, within, tol.position_mm,
                    tol.rotation_deg, reason, Pose(R, t).matrix @ pose.inverse().matrix if ok else None,
                    u_mm, u_deg)


def _unmixed(src: Source, pose: Pose, intr: CameraIntrinsics, render: Render, bleed_px: int, min_points: int) -> Source:
    """The samples of ``src`` (model frame, seen at ``pose``) farther than ``bleed_px`` from the twin's depth edges,
    where there are ``min_points`` of them (all of them otherwise, and without a band)."""
    if bleed_px <= 0 or len(src[0]) == 0:
        return src
    from twinspect.compare.comparison import CompareConfig
    from twinspect.compare.regions import silhouette_distance_px

    cam = src[0] @ pose.R.T + pose.t_mm
    z = np.maximum(cam[:, 2], 1e-6)
    h, w = render.depth_mm.shape
    u = np.clip(np.rint(intr.fx * cam[:, 0] / z + intr.cx).astype(np.int64), 0, w - 1)
    v = np.clip(np.rint(intr.fy * cam[:, 1] / z + intr.cy).astype(np.int64), 0, h - 1)
    m = bleed_px + 2  # the window's border counts as an edge: kept beyond the band
    y0, y1, x0, x1 = max(int(v.min()) - m, 0), min(int(v.max()) + m + 1, h), max(int(u.min()) - m, 0), \
        min(int(u.max()) + m + 1, w)
    dist = silhouette_distance_px(render.depth_mm[y0:y1, x0:x1], CompareConfig.silhouette_jump_mm)
    keep = dist[v - y0, u - x0] > bleed_px
    if np.count_nonzero(keep) < min_points:
        return src
    return src[0][keep], src[1][keep]


def fit_parts_locally(frame: RGBDFrame, model: TwinModel, render: Render, pose: Pose, sensor: SensorModel,
                      icp: ICPConfig | None = None, config: LocalFitConfig | None = None) -> list[LocalFit]:
    """Refine every part with a tolerance on its own visible surface, starting from the global ``pose``.

    Parameters
    ----------
    frame : RGBDFrame
    model : TwinModel
        The assembly; parts without a :class:`~twinspect.cad.Tolerance` are skipped.
    render : Render
        The twin at ``pose`` (its part map says which pixels show which part).
    pose : Pose
        The global model-to-camera pose.
    sensor : SensorModel
        The frame's sensor (the correspondence distance grows with its noise).
    icp : ICPConfig, optional
        Kernel, point-to-point weight and budgets of the solver.
    config : LocalFitConfig, optional

    Returns
    -------
    list of LocalFit
        One per part with a tolerance that is in view.
    """
    icp = icp or ICPConfig()
    config = config or LocalFitConfig()
    out = []
    for p in range(len(model.parts)):
        tol = model.parts[p].tolerance
        fit = None if tol is None else _fit_one(frame, model, render, pose, p, sensor, icp, config, tol)
        if fit is not None:
            out.append(fit)
    return out


def part_reach_mm(model: TwinModel) -> list[float]:
    """Per part, half the distance from its centre to the nearest centre of a part of its type (inf: none), mm:
    how far a search can move it before an identical neighbour could be mistaken for it."""
    vp = model.vertex_part
    centres = [model.vertices_mm[vp == p].mean(0) if np.any(vp == p) else None for p in range(len(model.parts))]
    reach = []
    for p, part in enumerate(model.parts):
        c = centres[p]
        d = [float(np.linalg.norm(centres[q] - c)) for q, o in enumerate(model.parts)
             if q != p and o.type == part.type and c is not None and centres[q] is not None]
        reach.append(0.5 * min(d) if d else math.inf)
    return reach


def search_refitter(frame: RGBDFrame, model: TwinModel, render: Render, pose: Pose, sensor: SensorModel,
                    icp: ICPConfig, config: LocalFitConfig, search_mm: float, reach_mm: list[float],
                    up: Callable[[], np.ndarray] | None = None) -> Callable[[int], LocalFit | None]:
    """``refit(part)``: :func:`refit_part` searching ``search_mm`` (and 10 deg times ``config.search_factor``);
    a fit that leaves that search by its offset is tried again as far as the assembly leaves room: twice the
    search at most, and at most ``reach_mm[part]`` (:func:`part_reach_mm`: no identical neighbour to slide onto).

    With ``up`` (the assembly's up in the model frame, asked for when first needed), a part seen nearer than the
    twin on most of its pixels is also fitted from where it would be lifted out of its seat along ``up`` by as
    much as the depth says (a bolt standing out of its hole: from its seat the fit slides onto the plate around
    it). That fit is kept where it is seen where it went on most of the part's pixels (:data:`_LIFTED_SEEN`: a
    lift moves all of it, a blob on its top explains only where it sits) and ranks above the other: ok first,
    then standing out of the twin where it is seen (a flat head also "fits" the plate it sank into), then
    fitness. With ``up`` too, a part whose silhouette is seen shifted along its support is fitted from there
    (:func:`_slide_start`), and a part turned on its support from half the search's turn either way
    (:func:`_turn_starts`: from in place the fit of a small part on a coarse sensor stops a few degrees round;
    not for a part round about up, a bolt standing in its hole, whose turn there moves none of its surface),
    ranked the same way."""
    factor = config.search_factor
    bound = Tolerance(search_mm / factor, 10.0)

    def refit(p: int) -> LocalFit | None:
        fit = refit_part(frame, model, render, pose, p, sensor, icp, config, bound)
        wide = min(2.0 * search_mm, reach_mm[p])
        if fit is not None and not fit.ok and fit.offset_mm > search_mm and wide > search_mm:
            fit = refit_part(frame, model, render, pose, p, sensor, icp, config, Tolerance(wide / factor, 10.0))
        if fit is not None and up is not None:
            u = np.asarray(up(), np.float64)
            far = max(wide, search_mm)
            bounds = Tolerance(far / factor, 10.0)
            slide = _slide_start(frame, render, pose, p, sensor, u, far)
            if slide is not None:
                slid = refit_part(frame, model, render, pose, p, sensor, icp, config, bounds, slide)
                if slid is not None and slid.ok and _rank(frame, render, p, slid) > _rank(frame, render, p, fit):
                    fit = slid
            lift = _lift_mm(frame, render, pose, p, sensor, u)
            if lift is not None and lift <= far:
                start = np.eye(4)
                start[:3, 3] = lift * u
                lifted = refit_part(frame, model, render, pose, p, sensor, icp, config, bounds, start)
                # seen on _LIFTED_SEEN of its pixels, it stands out (_STANDS_OUT below that): its rank is that
                if (lifted is not None and lifted.ok and _stands_out(frame, render, p, lifted) >= _LIFTED_SEEN
                        and (True, True, lifted.fitness) > _rank(frame, render, p, fit)):
                    fit = lifted
            spin = model.part_spins[p]
            cos_up = 0.0 if spin is None else abs(float(spin.axis @ u)) / max(float(np.linalg.norm(u)), 1e-12)
            round_about_up = spin is not None and spin.order == 0 and cos_up > _ROUND_ABOUT_UP
            starts = [] if round_about_up else _turn_starts(render, pose, p, frame.intrinsics, u,
                                                            0.5 * factor * bound.rotation_deg)
            for start in starts:
                # only from a start that already matches as much as the fit did (a few degrees from the turn)
                turned = refit_part(frame, model, render, pose, p, sensor, icp, config, bound, start,
                                    fit.fitness if fit.ok else None)
                # taken where it found a better fit at another turn (by more than half the guard band, as the
                # position rule's "in place"): back where the fit was, it is the same fit measured again
                if (turned is not None and turned.ok and _rank(frame, render, p, turned) > _rank(frame, render, p, fit)
                        and (not fit.ok or abs(turned.rotation_deg - fit.rotation_deg) > 0.5 * fit.uncertainty_deg)):
                    fit = turned
        return fit

    return refit


def _slide_start(frame: RGBDFrame, render: Render, pose: Pose, p: int, sensor: SensorModel, up: np.ndarray,
                 reach_mm: float, max_pixels: int = 600) -> np.ndarray | None:
    """A (4, 4) model-frame start for the refit of part ``p`` slid along its support (across ``up``): where the
    frame shows the part's depth pattern (its twin pixels shifted in the image, up to ``reach_mm`` at its range,
    matching the frame's depth up to one offset within 3 x the sensor's noise) on :data:`_SLID_GAIN` more of its
    pixels than in place; None otherwise. A flat top slid further than the fit's correspondences reach reads in
    place to ICP (point-to-plane on a plane holds no lateral force); its silhouette says where it went."""
    ys, xs = np.nonzero((render.part_id == p) & (render.depth_mm > 0))
    if len(ys) < 20:
        return None
    if len(ys) > max_pixels:
        keep = np.linspace(0, len(ys) - 1, max_pixels).astype(np.int64)
        ys, xs = ys[keep], xs[keep]
    k = frame.intrinsics
    zt = render.depth_mm[ys, xs].astype(np.float64)
    z = float(median(zt))
    r = int(math.ceil(reach_mm * math.sqrt(k.fx * k.fy) / z))
    if r < 1:
        return None
    tol = 3.0 * max(sensor.noise_at(z) + sensor.step_at(z), 1e-3)
    fd = frame.depth_mm
    h, w = fd.shape

    def agree(dy: int, dx: int) -> tuple[float, float]:
        yy, xx = ys + dy, xs + dx
        inside = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
        d = np.where(inside, fd[np.clip(yy, 0, h - 1), np.clip(xx, 0, w - 1)], 0).astype(np.float64)
        ok = d > 0
        if np.count_nonzero(ok) < 0.5 * len(ys):
            return 0.0, 0.0
        off = float(median(d[ok] - zt[ok]))
        return float(np.count_nonzero(ok & (np.abs(d - zt - off) < tol))) / len(ys), off

    step = max(1, r // 8)
    grid = [(dy, dx) for dy in range(-r, r + 1, step) for dx in range(-r, r + 1, step) if dy * dy + dx * dx <= r * r]
    scores = {c: agree(*c) for c in grid}
    best = max(scores, key=lambda c: scores[c][0])
    for _ in range(2):  # then pixel by pixel around the best
        around = [(best[0] + a, best[1] + b) for a in range(-step, step + 1) for b in range(-step, step + 1)]
        scores.update({c: agree(*c) for c in around if c not in scores})
        best = max(scores, key=lambda c: scores[c][0])
    here = scores.get((0, 0)) or agree(0, 0)
    if best == (0, 0) or scores[best][0] < here[0] + _SLID_GAIN:
        return None
    # the shift of the part's visible points in the camera, across up in the model frame
    off = scores[best][1]
    a = backproject_pixels(render.depth_mm, k, ys, xs)
    b = backproject(k, ys + best[0], xs + best[1], zt + off)
    t = pose.R.T @ (b.mean(0) - a.mean(0))
    u = np.asarray(up, np.float64) / max(float(np.linalg.norm(up)), 1e-12)
    start = np.eye(4)
    start[:3, 3] = t - float(t @ u) * u
    return start


def _turn_starts(render: Render, pose: Pose, p: int, intr: CameraIntrinsics, up: np.ndarray, deg: float
                 ) -> list[np.ndarray]:
    """Two (4, 4) model-frame starts for the refit of part ``p``: turned by ``deg`` either way about ``up``
    through the centre of its visible surface (none where it shows fewer than 20 pixels)."""
    ys, xs = np.nonzero((render.part_id == p) & (render.depth_mm > 0))
    if len(ys) < 20 or deg <= 0:
        return []
    c = pose.R.T @ (backproject_pixels(render.depth_mm, intr, ys, xs).mean(0) - pose.t_mm)
    u = np.asarray(up, np.float64) / max(float(np.linalg.norm(up)), 1e-12)
    out = []
    for a in (deg, -deg):
        R = rodrigues(np.deg2rad(a) * u)
        start = np.eye(4)
        start[:3, :3], start[:3, 3] = R, c - R @ c
        out.append(start)
    return out


_ROUND_ABOUT_UP = math.cos(math.radians(10.0))  # a part round about an axis within 10 deg of up: no turned starts

_SLID_GAIN = 0.15  # share of the part's pixels that must agree more slid than in place for the slid start

_STANDS_OUT = 0.3  # share of a moved part's pixels that must stand out of the twin for a refit to be taken as seen
# ... for the fit from the lifted start: bolts lifted 11-13 mm out of their holes stand out on 0.81-0.88 of their
# pixels, the same bolts with a 1 cm^3 blob on the head (read as lifted by 11 mm) on 0.49-0.51
_LIFTED_SEEN = 0.7


def _lift_mm(frame: RGBDFrame, render: Render, pose: Pose, p: int, sensor: SensorModel, up: np.ndarray
             ) -> float | None:
    """How far along ``up`` (model frame) part ``p`` would be lifted for the depth the frame shows on it; None
    unless most of its valid pixels are nearer than the twin by more than the sensor's noise and ``up`` faces the
    camera. Its faces across ``up`` (a bolt's head, a block's top) hold most of those pixels: a face moved by
    ``L`` along its normal is seen ``L / cos`` nearer along a ray at ``cos`` to it, so ``L`` is the median nearer
    deviation times the cosine of ``up`` with the optical axis."""
    mine = (render.part_id == p) & (frame.depth_mm > 0) & (render.depth_mm > 0)
    if not mine.any():
        return None
    dz = frame.depth_mm[mine].astype(np.float64) - render.depth_mm[mine].astype(np.float64)
    z = float(median(render.depth_mm[mine]))
    near = dz < -3.0 * max(sensor.noise_at(z) + sensor.step_at(z), 1e-6)
    if near.mean() < 0.5:
        return None
    toward = float((pose.R @ np.asarray(up, np.float64))[2])  # up's z in the camera (< 0: facing it)
    if toward > -0.2:
        return None
    return float(median(dz[near])) * toward


def _rank(frame: RGBDFrame, render: Render, p: int, fit: LocalFit) -> tuple[bool, bool, float]:
    """How a refit of part ``p`` compares with another: ok, standing out where it is seen, fitness."""
    return fit.ok, fit.ok and _stands_out(frame, render, p, fit) >= _STANDS_OUT, fit.fitness


def _stands_out(frame: RGBDFrame, render: Render, p: int, fit: LocalFit) -> float:
    """The share of part ``p``'s twin pixels, moved as ``fit`` says, that land where the frame shows them (within
    a quarter of the move, at least 2 mm) and nearer than the twin there: a part that is there stands out of the
    twin where it went."""
    if fit.camera_delta is None:
        return 0.0
    ys, xs = np.nonzero(render.part_id == p)
    uv, z = moved_pixels(render.depth_mm, frame.intrinsics, ys, xs, fit.camera_delta)
    if not len(z):
        return 0.0
    seen = frame.depth_mm[uv[:, 1], uv[:, 0]].astype(np.float64)
    twin = render.depth_mm[uv[:, 1], uv[:, 0]].astype(np.float64)
    tol = max(2.0, 0.25 * fit.offset_mm)
    there = (seen > 0) & (np.abs(seen - z) < tol) & ((twin <= 0) | (seen < twin - tol))
    return float(np.count_nonzero(there) / len(z))

