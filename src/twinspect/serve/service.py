"""What the station service does with a frame: admit it, order it within its scene, have a worker inspect it,
commit the answer, then answer and tell the live page.

A frame id is answered once: a resend of a stored id gets the stored answer, one of an id in flight waits for it.
The views of a scene go one after another, each starting from the pose the scene's first judged view put in the
world (``world_to_camera @ model_to_world``, as :meth:`~twinspect.inspect.Inspector.inspect_views`). More frames
than ``workers + queue`` are refused with 503 and a ``Retry-After``. A worker that dies on a frame gets it a 503
(resend); a frame that stops a worker twice is answered with ``unknown`` verdicts.
"""

from __future__ import annotations

import asyncio
import datetime as _dt
import logging
import sqlite3
import time
import uuid
from collections import deque
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import numpy as np

from twinspect.core.pose import Pose
from twinspect.serve.errors import BadRequest, Busy, WorkerDied
from twinspect.serve.page import Broadcaster
from twinspect.serve.pool import WorkerPool
from twinspect.serve.settings import ServeSettings, ServiceInfo
from twinspect.serve.store import Store
from twinspect.serve.upload import Upload
from twinspect.serve.worker import Job, unknown_result

__all__ = ["Service"]

log = logging.getLogger(__name__)


def _pose_dict(p: Pose) -> dict[str, list[float]]:
    return {"R": p.R.reshape(-1).tolist(), "t_mm": p.t_mm.tolist()}


def _pose(d: dict[str, Any]) -> Pose:
    return Pose(np.reshape(d["R"], (3, 3)), np.asarray(d["t_mm"], float))


class Service:
    """The state of one running service (created by the app's lifespan, on its event loop).

    ``recent`` holds the last answers, newest first (what the live page lists; read from the store at start).
    """

    def __init__(self, settings: ServeSettings, info: ServiceInfo, pool: WorkerPool, store: Store) -> None:
        self.settings, self.info, self.pool, self.store = settings, info, pool, store
        self.started = time.time()
        self.events = Broadcaster()
        self._inflight: dict[str, asyncio.Future[None]] = {}
        self._scenes: dict[str, tuple[asyncio.Lock, int]] = {}
        self._images: dict[str, asyncio.Event] = {}
        self._crashes: dict[str, int] = {}
        self.admitted = 0
        self.recent: deque[dict[str, Any]] = deque(store.latest(20 * settings.recent), maxlen=20 * settings.recent)
        pool.on_images = self._images_done

    # ------------------------------------------------------------------------------------------------
    def _images_done(self, frame_id: str, names: list[str]) -> None:
        ev = self._images.pop(frame_id, None)
        if ev is not None:
            ev.set()

    async def images_ready(self, frame_id: str, timeout_s: float) -> None:
        """Wait (up to ``timeout_s``) while the images of ``frame_id`` are being written."""
        ev = self._images.get(frame_id)
        if ev is not None:
            try:
                await asyncio.wait_for(ev.wait(), timeout_s)
            except TimeoutError:
                pass

    @asynccontextmanager
    async def _scene_turn(self, scene: str | None) -> AsyncIterator[None]:
        """One view of ``scene`` at a time, in arrival order (no lock without a scene)."""
        if scene is None:
            yield
            return
        lock, users = self._scenes.get(scene, (asyncio.Lock(), 0))
        self._scenes[scene] = (lock, users + 1)
        try:
            async with lock:
                yield
        finally:
            lock, users = self._scenes[scene]
            if users <= 1:
                del self._scenes[scene]
            else:
                self._scenes[scene] = (lock, users - 1)

    @property
    def queue_length(self) -> int:
        """Frames admitted and not yet on a worker."""
        return max(self.admitted - self.pool.busy, 0)

    # ------------------------------------------------------------------------------------------------
    async def inspect(self, up: Upload, received_at: float, upload_ms: float = 0.0) -> tuple[dict[str, Any], bool]:
        """The answer to one upload and whether it is a resend (answered from the store); ``upload_ms``: the time
        the upload took to read and check (for the answer's ``service_ms``)."""
        frame_id = up.frame_id or uuid.uuid4().hex
        while True:
            stored = self.store.get(frame_id)  # an indexed read of the WAL reader: microseconds
            if stored is not None:
                return stored, True
            pending = self._inflight.get(frame_id)
            if pending is None:
                break
            await asyncio.shield(pending)
        limit = self.settings.workers + self.settings.queue
        if self.admitted >= limit:
            raise Busy(f"the queue is full ({self.admitted} frames in work, limit {limit}); resend later",
                       self.pool.retry_after(self.queue_length))
        done: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._inflight[frame_id] = done
        self.admitted += 1
        try:
            async with self._scene_turn(up.scene):
                record = await self._inspect_admitted(up, frame_id, received_at, upload_ms)
        finally:
            self.admitted -= 1
            del self._inflight[frame_id]
            done.set_result(None)
        return record, False

    async def _inspect_admitted(self, up: Upload, frame_id: str, received_at: float, upload_ms: float
                                ) -> dict[str, Any]:
        job, model_to_world = await self._job(up, frame_id, received_at)
        if job.images:
            self._images[frame_id] = asyncio.Event()
        try:
            msg, wait_ms, run_ms = await self.pool.run(job, self.settings.frame_timeout_s)
        except WorkerDied as exc:
            self._images_done(frame_id, [])
            record = self._after_crash(frame_id, str(exc), job)
        except BaseException:  # no worker (503), or the request was cancelled: no images will come
            self._images_done(frame_id, [])
            raise
        else:
            if msg[0] == "bad":
                self._images_done(frame_id, [])
                raise BadRequest(msg[3], msg[2])
            record = msg[2]
            record["service_ms"] = {"upload": round(upload_ms, 3), "wait_for_worker": round(wait_ms, 3),
                                    "decode": round(msg[3]["decode"], 3),
                                    "decode_color_overlapped": round(msg[3]["decode_color"], 3),
                                    "worker": round(run_ms, 3)}
        record["links"] = self._links(frame_id, record.get("images", {}))
        self._commit(record, received_at, up, model_to_world)
        return record

    async def _job(self, up: Upload, frame_id: str, received_at: float) -> tuple[Job, dict[str, Any] | None]:
        """The worker's job: the initial pose (given, or carried through the scene) and the answer's extras."""
        model_to_world, view = None, None
        if up.scene is not None:
            model_to_world, view = self.store.scene_state(up.scene)
        initial, source = None, "external"
        if up.pose is not None:
            initial = up.pose
        elif model_to_world is not None and up.world_to_camera is not None:
            initial, source = up.world_to_camera @ _pose(model_to_world), "carried"
        extra = {"id": frame_id, "scene": up.scene, "view": view, "model": self.info.model_name,
                 "received_at": _dt.datetime.fromtimestamp(received_at, _dt.timezone.utc).isoformat(),
                 "world_to_camera": None if up.world_to_camera is None else _pose_dict(up.world_to_camera),
                 "inputs": {"rgb_bytes": len(up.rgb), "depth_bytes": len(up.depth), "depth_scale": up.depth_scale,
                            "pose_given": up.pose is not None}}
        pose = None if initial is None else (initial.R.reshape(-1).tolist(), initial.t_mm.tolist())
        return Job(frame_id, up.rgb, up.depth, up.depth_scale, pose, source, extra, self.settings.images,
                   up.rgb_ext), model_to_world

    def _after_crash(self, frame_id: str, reason: str, job: Job) -> dict[str, Any]:
        """A worker died on the frame: the first time 503 (resend it), the second time ``unknown`` verdicts."""
        from twinspect.inspect.outputs import result_record
        from twinspect.report.words import banner

        n = self._crashes[frame_id] = self._crashes.get(frame_id, 0) + 1
        if n < 2:
            raise Busy(f"{reason}; a new worker is starting: resend the frame", 5)
        del self._crashes[frame_id]
        record = result_record(unknown_result(self.info.parts, f"the inspection stopped twice on this frame "
                                                               f"({reason})"), job.extra)
        record["banner"], record["images"] = banner(record["verdicts"]), {}
        return record

    @staticmethod
    def _links(frame_id: str, images: dict[str, Any]) -> dict[str, Any]:
        base = f"/results/{frame_id}"
        links: dict[str, Any] = {"self": base}
        for kind, name in images.items():
            if kind == "crops":
                links["crops"] = {part: f"{base}/images/{n}" for part, n in name.items()}
            else:
                links[kind] = f"{base}/images/{name}"
        return links

    def _commit(self, record: dict[str, Any], received_at: float, up: Upload,
                      model_to_world: dict[str, Any] | None) -> None:
        """Store the frame and its parts (before the answer goes out); fix the scene's object in the world."""
        from twinspect.report.words import evidence_words

        parts = [{**v, "words": evidence_words(v)} for v in record["verdicts"]]
        # on the loop: a commit takes well under a ms (several with --fsync), less than a thread's round trip
        try:
            seq, _ = self.store.put(record, parts, received_at)
        except sqlite3.Error as exc:  # never an answer that is not stored
            log.error("frame %s: not stored: %s", record["id"], exc)
            raise Busy(f"the answer could not be stored ({exc}); resend the frame", 10) from None
        record["seq"] = seq
        if up.scene is not None and model_to_world is None and up.world_to_camera is not None \
                and record.get("pose") is not None:
            m2w = up.world_to_camera.inverse() @ _pose(record["pose"])
            self.store.set_scene_pose(up.scene, _pose_dict(m2w))

    # ------------------------------------------------------------------------------------------------
    async def publish(self, record: dict[str, Any]) -> None:
        """Push a new frame to the live pages (rendered once, sent to every page); run after its answer is sent."""
        from twinspect.serve.page import render_panels

        self.recent.appendleft(record)
        if not self.events.listeners:
            return
        try:
            self.events.publish("frame", {"id": record["id"], "seq": record.get("seq"), "banner": record["banner"],
                                          **render_panels(record, list(self.recent), self.settings.recent)})
        except Exception:  # the page misses one update; the answer and the store are not affected
            log.exception("frame %s: live page not updated", record.get("id"))

    def health(self) -> dict[str, Any]:
        return {"status": "ok" if self.pool.alive else "degraded", "model": self.info.model_name,
                "parts": len(self.info.parts), "camera": {"width": self.info.width, "height": self.info.height,
                                                          "depth_scale": self.info.depth_scale},
                "renderer": self.settings.renderer, "detector": self.settings.detector,
                "station": None if self.settings.station is None else str(self.settings.station),
                "workers": self.pool.describe(),
                "queue": {"length": self.queue_length, "in_work": self.admitted,
                          "limit": self.settings.workers + self.settings.queue},
                "frames_stored": self.store.count(), "uptime_s": round(time.time() - self.started, 1)}
