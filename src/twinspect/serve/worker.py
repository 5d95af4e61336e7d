"""A worker process of the station service: one Inspector (model, renderer with its GL context, detector), made in
the process that uses it, inspecting one frame at a time.

Protocol on its pipe (pickled tuples): the worker sends ``("ready", info)`` once, then for every :class:`Job` it
receives ``("result", id, record, decode)`` (``decode``: ``{"decode": ms before the pipeline could start,
"decode_color": the colour image's own ms, decoded meanwhile}``) or ``("bad", id, status, message)`` as soon as
the verdicts are known, and is ready for the next frame; a thread writes the frame's images meanwhile and then sends
``("images", id, names)``. ``None`` (or the pipe closing: the service died) ends it.
"""

from __future__ import annotations

import logging
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from twinspect.core.errors import FrameError, TwinspectError

if TYPE_CHECKING:
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.core.frame import RGBDFrame
    from twinspect.inspect.pipeline import InspectionResult, Inspector

__all__ = ["Job", "Outcome", "run_job", "unknown_result", "image_links", "write_images", "worker_main"]

log = logging.getLogger(__name__)


@dataclass
class Job:
    """One frame to inspect: the uploaded bytes as sent, the depth scale, an initial pose and the answer's extras.

    ``initial_pose`` is ``(R (9 values, row-major), t_mm (3))`` or None; ``pose_source`` is ``external`` or
    ``carried``. ``extra`` goes into the result record as is.
    """

    id: str
    rgb: bytes
    depth: bytes
    depth_scale: float
    initial_pose: tuple[list[float], list[float]] | None = None
    pose_source: str = "external"
    extra: dict[str, Any] = field(default_factory=dict)
    images: bool = True
    rgb_ext: str = "png"
    shared: tuple[int, int] | None = None  # the images' sizes when they came in the worker's shared buffer


def _attach(name: str | None) -> Any:
    """The shared buffer the service hands frames over in (the service owns and removes it; a spawned worker
    shares the service's resource tracker, which removes it should the service be killed)."""
    if name is None:
        return None
    from multiprocessing import shared_memory

    return shared_memory.SharedMemory(name=name)


def _unpack(job: Job, shm: Any) -> Job:
    if job.shared is None or shm is None:
        return job
    n_rgb, n_depth = job.shared
    job.rgb, job.depth = bytes(shm.buf[:n_rgb]), bytes(shm.buf[n_rgb:n_rgb + n_depth])
    job.shared = None
    return job


@dataclass
class Outcome:
    """What a job came to: ``status`` 200 with ``record`` (and the result and frame, for the images), or a 4xx
    with ``message``."""

    status: int
    record: dict[str, Any] | None = None
    message: str = ""
    result: InspectionResult | None = None
    frame: RGBDFrame | None = None
    decode_ms: float = 0.0  # before the pipeline could start: the depth (and the colour, without a thread pool)
    decode_color_ms: float = 0.0  # the colour image's own decoding (overlapping the depth-only stages with a pool)


def unknown_result(parts: tuple[tuple[int, str, str], ...], reason: str, timings: dict[str, float] | None = None
                   ) -> InspectionResult:
    """An inspection result with every part ``unknown`` for ``reason`` (a frame the pipeline could not judge)."""
    from twinspect.inspect.pipeline import InspectionResult
    from twinspect.inspect.verdicts import PartVerdict

    verdicts = [PartVerdict(i, name, typ, "unknown", 0.0, MappingProxyType({"reason": reason}), np.zeros((0, 0), bool))
                for i, name, typ in parts]
    return InspectionResult(None, "failed", "global", reason, None, None, None, None, verdicts,
                            dict(timings or {"total": 0.0}))


def _decode(job: Job, intr: CameraIntrinsics, pool: ThreadPoolExecutor | None) -> tuple[RGBDFrame, list[float]]:
    """The frame from the uploaded bytes, decoded as the CLI reads files, and the ms the colour image took.

    With ``pool`` the depth is decoded first, alone (two decodes at once slow each other on a small machine), then
    the colour image on its thread while the pipeline's depth-only stages (sensor, pose refinement) run: the frame
    is a :class:`~twinspect.core.frame.PendingColorFrame`, and the list gets the colour's ms once it is decoded.
    Without, both are decoded here, one after the other.
    """
    from twinspect.core.frame import PendingColorFrame, RGBDFrame
    from twinspect.io.images import decode_depth, decode_rgb

    color_ms: list[float] = []

    def color() -> np.ndarray:
        t0 = time.perf_counter()
        try:
            return decode_rgb(job.rgb, intr, "rgb")
        finally:
            color_ms.append((time.perf_counter() - t0) * 1000)

    if pool is None:
        rgb = color()
        return RGBDFrame(rgb, decode_depth(job.depth, job.depth_scale, intr, "depth"), intr), color_ms
    depth = decode_depth(job.depth, job.depth_scale, intr, "depth")  # alone: the two decodes share the cores
    pending = pool.submit(color)
    return PendingColorFrame(pending.result, depth, intr), color_ms


def image_links(res: InspectionResult, rgb_ext: str) -> dict[str, Any]:
    """The images a frame gets (names in its folder): camera image, overlay, render, heatmaps, defect crops."""
    names: dict[str, Any] = {"rgb": f"rgb.{rgb_ext}", "overlay": "overlay.png"}
    if res.window_render is not None:  # not res.render: that pastes the full-frame maps (the image writer's work)
        names["render"] = "render.png"
    if res.window_comparison is not None:
        names["depth_dev"], names["color_dev"] = "depth_dev.png", "color_dev.png"
    crops = {v.part_name: f"crop_{v.part_name}_{v.verdict}.png" for v in res.defects
             if v.mask is not None and v.mask.size and v.mask.any()}
    if crops:
        names["crops"] = crops
    return names


def run_job(inspector: Inspector, parts: tuple[tuple[int, str, str], ...], intr: CameraIntrinsics, job: Job,
            pool: ThreadPoolExecutor | None = None) -> Outcome:
    """Decode and inspect one frame. Bad images are a 4xx; a pipeline that fails gives ``unknown`` verdicts."""
    from twinspect.core.pose import Pose
    from twinspect.inspect.outputs import result_record
    from twinspect.report.words import banner

    t0 = time.perf_counter()
    try:
        frame, color_ms = _decode(job, intr, pool)
    except TwinspectError as exc:
        return _bad_image(exc)
    decode_ms = (time.perf_counter() - t0) * 1000
    initial = None if job.initial_pose is None else Pose(np.reshape(job.initial_pose[0], (3, 3)),
                                                         np.asarray(job.initial_pose[1], float))
    try:
        res = inspector.inspect(frame, initial_pose=initial, pose_source=job.pose_source)
    except Exception as exc:  # a frame the pipeline cannot judge is answered, with unknown verdicts
        res = None
        failure = exc
    try:  # a colour image that did not decode is the upload's fault, whatever the pipeline made of it
        _ = frame.rgb
    except TwinspectError as exc:
        return _bad_image(exc)
    if res is None:
        log.error("frame %s: the pipeline failed", job.id, exc_info=failure)
        res = unknown_result(parts, f"the pipeline failed on this frame: {type(failure).__name__}: {failure}",
                             {"total": (time.perf_counter() - t0) * 1000 - decode_ms})
    record = result_record(res, job.extra)
    record["banner"] = banner(record["verdicts"])
    record["images"] = image_links(res, job.rgb_ext) if job.images else {}
    return Outcome(200, record, result=res, frame=frame, decode_ms=decode_ms, decode_color_ms=sum(color_ms))


def _bad_image(exc: TwinspectError) -> Outcome:
    """An image that does not decode: the wrong size is 422, an unreadable image 400."""
    return Outcome(422 if isinstance(exc, FrameError) else 400, message=str(exc))


def write_images(out: Outcome, job: Job, folder: Path) -> list[str]:
    """Write the frame's images (atomically) into ``folder``: the upload as sent, overlay, render, fast heatmaps
    with colour bars, a zoomed crop of each defect. Returns the names written."""
    from twinspect.inspect.outputs import twin_rgb, write_heatmaps
    from twinspect.io.atomic import atomic_write_bytes
    from twinspect.io.images import write_rgb
    from twinspect.report.figures import defect_crop_png, overlay_png

    res, frame = out.result, out.frame
    assert res is not None and frame is not None and out.record is not None  # only for answered frames
    names = out.record["images"]
    atomic_write_bytes(folder / names["rgb"], job.rgb)
    regions = [(v.mask, v.verdict, v.part_name) for v in res.defects if v.mask is not None and v.mask.size]
    overlay_png(frame.rgb, regions, folder / names["overlay"],
                title=None if res.pose is not None else f"pose failed: {res.reason}")
    render_rgb = twin_rgb(res)
    if render_rgb is not None:
        write_rgb(folder / names["render"], render_rgb)
    write_heatmaps(res, frame, folder / names["depth_dev"], folder / names["color_dev"])  # none without a comparison
    for v in res.defects:
        if v.part_name in names.get("crops", {}):
            defect_crop_png(frame.rgb, np.asarray(v.mask, bool), v.verdict, folder / names["crops"][v.part_name])
    return [n for k, n in names.items() if k != "crops"] + list(names.get("crops", {}).values())


def _build(settings_dict: dict[str, Any]) -> tuple[Inspector, tuple[tuple[int, str, str], ...], CameraIntrinsics]:
    from twinspect.cad import load_model
    from twinspect.inspect import InspectConfig, Inspector
    from twinspect.io.bop import read_camera_json
    from twinspect.serve.settings import ServeSettings

    s = ServeSettings.from_dict(settings_dict)
    intr, _ = read_camera_json(s.camera)
    model = load_model(s.model, unit=s.mesh_unit)
    station = None
    if s.station is not None:
        from twinspect.inspect.station import read_station

        station = read_station(s.station)
    ins = Inspector(model, InspectConfig(renderer=s.renderer, detector=s.detector, method=s.method), station=station)
    return ins, tuple((p.index, p.name, p.type) for p in model.parts), intr


def _warm_up(ins: Inspector, intr: CameraIntrinsics, pool: ThreadPoolExecutor) -> None:
    """Inspect the twin's own render once (with and without a pose), so the first real frame finds every stage
    imported and every buffer made: the service answers it as fast as the next."""
    from twinspect.core.pose import Pose
    from twinspect.io.images import encode_png

    try:
        dist = max(500.0, 3.0 * float(np.ptp(ins.model.vertices_mm, axis=0).max()))
        pose = Pose(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, dist]))
        render = ins.renderer.render(pose, intr)
        depth = np.where(render.mask, render.depth_mm, 0).astype(np.float32)
        job = Job("warm-up", encode_png(render.rgb), encode_png(np.rint(depth * 10).astype(np.uint16)), 0.1)
        ins.inspect(_decode(job, intr, pool)[0], initial_pose=pose)  # as a frame comes: the colour on its thread
        ins.inspect(_decode(job, intr, pool)[0])
    except Exception:  # a warm-up is only a warm-up
        log.debug("warm-up inspection failed", exc_info=True)


class _ImageWriter:
    """Writes the images of answered frames on a thread of the worker, while the worker takes the next frame;
    at most two frames behind (then the worker waits: the images keep up)."""

    def __init__(self, conn: Any, send: Any, out_dir: Path) -> None:
        import queue
        import threading

        self._send, self._out_dir = send, out_dir
        self._jobs: queue.Queue[tuple[Outcome, Job] | None] = queue.Queue(maxsize=2)
        self._thread = threading.Thread(target=self._run, name="images", daemon=True)
        self._thread.start()

    def put(self, out: Outcome, job: Job) -> None:
        self._offer((out, job))

    def _offer(self, item: tuple[Outcome, Job] | None) -> None:
        """Queue ``item`` while the writer runs; once it has stopped (the service is gone) there is nobody to write
        for, and waiting on its full queue would keep this worker alive for ever."""
        import queue

        while self._thread.is_alive():
            try:
                self._jobs.put(item, timeout=0.5)
                return
            except queue.Full:
                continue

    def _run(self) -> None:
        while (item := self._jobs.get()) is not None:
            out, job = item
            written: list[str] = []
            try:
                written = write_images(out, job, self._out_dir / job.id)
            except Exception:  # the answer stands; a missing image is reported by its link (404)
                log.exception("frame %s: images not written", job.id)
            if not self._send(("images", job.id, written)):
                return

    def close(self) -> None:
        self._offer(None)
        self._thread.join(60.0)


def worker_main(conn: Any, settings_dict: dict[str, Any], shared: str | None = None) -> None:
    """The worker process: build the Inspector here (its GL context belongs to this process), then serve jobs
    (their images in the shared memory ``shared`` when the service put them there)."""
    import signal
    import threading

    # Ctrl-C or a service manager's SIGTERM reach the whole process group: the service stops, then its workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        ins, parts, intr = _build(settings_dict)
    except Exception as exc:  # reported to the service, which stops with this line
        conn.send(("failed", f"{type(exc).__name__}: {exc}" if not isinstance(exc, TwinspectError) else str(exc)))
        return
    pool = ThreadPoolExecutor(1, thread_name_prefix="decode")
    _warm_up(ins, intr, pool)
    lock = threading.Lock()

    def send(msg: tuple[Any, ...]) -> bool:
        try:
            with lock:
                conn.send(msg)
            return True
        except (BrokenPipeError, EOFError, OSError):  # the service is gone
            return False

    send(("ready", {"renderer": type(ins.renderer).__name__, "detector": type(ins.detector).__name__}))
    images = _ImageWriter(conn, send, Path(settings_dict["out"]) / "images")
    shm = _attach(shared)
    with pool:
        while True:
            try:
                job = conn.recv()
            except (EOFError, OSError):
                break
            if job is None:
                break
            out = run_job(ins, parts, intr, _unpack(job, shm), pool)
            if out.record is None:
                ok = send(("bad", job.id, out.status, out.message))
            else:
                decode = {"decode": out.decode_ms, "decode_color": out.decode_color_ms}
                ok = send(("result", job.id, out.record, decode))
                if job.images:
                    images.put(out, job)
            if not ok:
                break
    images.close()
    ins.close()
    if shm is not None:
        shm.close()
