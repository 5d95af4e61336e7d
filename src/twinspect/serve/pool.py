"""The worker processes of the station service, seen from the main process.

Each worker (:mod:`~twinspect.serve.worker`) holds its own Inspector. A frame waits (FIFO) for an idle worker,
is sent to it, and its answer comes back as soon as the verdicts are known; the worker is then idle again (it
writes the frame's images on a thread of its own and says when they are written). The pipe of each worker
is read on the event loop as its messages arrive. A worker that dies (or overruns its time limit and is
stopped) fails its frame with :class:`WorkerDied` and is replaced.
"""

from __future__ import annotations

import asyncio
import logging
import math
import multiprocessing
import socket
import statistics
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

from twinspect.serve.errors import Busy, ServeError, WorkerDied
from twinspect.serve.settings import ServeSettings
from twinspect.serve.worker import Job, worker_main

__all__ = ["WorkerPool"]

SHARED_BYTES = 32 << 20  # per worker: a 2 MP frame's PNGs fit; a larger upload goes through the pipe

log = logging.getLogger(__name__)


def _widen(conn: Any, size: int = 8 << 20) -> None:
    """Let a frame (~1 MB of PNGs for VGA) pass the pipe in one write instead of several round trips through the
    scheduler (the kernel caps the size at net.core.wmem_max / rmem_max)."""
    s = socket.fromfd(conn.fileno(), socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, size)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    except OSError:
        pass
    finally:
        s.close()


@dataclass(eq=False)
class _Worker:
    index: int
    process: Any
    conn: Any
    info: dict[str, Any] = field(default_factory=dict)
    job_id: str | None = None
    future: asyncio.Future | None = None
    dead: bool = False
    drawing: set[str] = field(default_factory=set)  # frames whose images it is writing
    shm: Any = None  # the shared buffer frames are handed over in


class WorkerPool:
    """``settings.workers`` worker processes (spawned: nothing of the service's state is inherited).

    Parameters
    ----------
    settings : ServeSettings
    on_images : callable, optional
        ``on_images(frame_id, image_names)`` when a worker has written a frame's images (or died trying).
    """

    def __init__(self, settings: ServeSettings, on_images: Callable[[str, list[str]], None] | None = None) -> None:
        self.settings = settings
        self.on_images = on_images
        self._ctx = multiprocessing.get_context("spawn")
        self._workers: list[_Worker] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._idle: asyncio.Queue[_Worker] | None = None
        self._durations: deque[float] = deque(maxlen=64)
        self._closing = False
        self._tasks: set[asyncio.Task[None]] = set()
        self.waiting = 0

    # ------------------------------------------------------------------------------------------------
    def _spawn(self, index: int) -> _Worker:
        from multiprocessing import shared_memory

        parent, child = self._ctx.Pipe()
        _widen(parent)
        _widen(child)
        try:  # frames go to the worker through shared memory, not copied through the pipe
            shm = shared_memory.SharedMemory(create=True, size=SHARED_BYTES)
        except OSError:
            shm = None
        proc = self._ctx.Process(target=worker_main, args=(child, self.settings.to_dict(), shm and shm.name),
                                 daemon=True, name=f"twinspect-worker-{index}")
        proc.start()
        child.close()
        return _Worker(index, proc, parent, shm=shm)

    @staticmethod
    def _wire(w: _Worker, job: Job) -> Job:
        """The job as sent: its images copied into the worker's shared buffer when they fit."""
        n_rgb, n_depth = len(job.rgb), len(job.depth)
        if w.shm is None or n_rgb + n_depth > w.shm.size:
            return job
        w.shm.buf[:n_rgb] = job.rgb
        w.shm.buf[n_rgb:n_rgb + n_depth] = job.depth
        return replace(job, rgb=b"", depth=b"", shared=(n_rgb, n_depth))

    @staticmethod
    def _release(w: _Worker) -> None:
        if w.shm is not None:
            w.shm.close()
            w.shm.unlink()
            w.shm = None

    @staticmethod
    def _wait_ready(w: _Worker, timeout_s: float) -> None:
        if not w.conn.poll(timeout_s):
            w.process.kill()
            raise ServeError(f"worker {w.index} did not start within {timeout_s:.0f} s", 500)
        try:
            msg = w.conn.recv()
        except (EOFError, OSError):
            raise ServeError(f"worker {w.index} stopped while starting (exit code {w.process.exitcode})", 500
                             ) from None
        if msg[0] != "ready":
            raise ServeError(f"worker {w.index} could not start: {msg[1]}", 500)
        w.info = msg[1]

    def start(self, timeout_s: float = 300.0) -> None:
        """Spawn every worker and wait until each has built its Inspector (raises ServeError when one fails)."""
        self._workers = [self._spawn(i) for i in range(self.settings.workers)]
        try:
            for w in self._workers:
                self._wait_ready(w, timeout_s)
        except ServeError:
            self.close()
            raise

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        """Start serving jobs on ``loop`` (call from the loop, after :meth:`start`)."""
        self._loop = loop
        self._idle = asyncio.Queue()
        for w in self._workers:
            self._listen(w)
            self._idle.put_nowait(w)

    def _listen(self, w: _Worker) -> None:
        """Read the worker's messages on the loop as they arrive (no thread between the worker and the answer)."""
        assert self._loop is not None  # attach() set it
        self._loop.add_reader(w.conn.fileno(), self._readable, w)

    def _readable(self, w: _Worker) -> None:
        try:
            while w.conn.poll(0):
                self._on_message(w, w.conn.recv())
        except (EOFError, OSError):
            assert self._loop is not None  # attach() set it
            self._loop.remove_reader(w.conn.fileno())
            self._on_exit(w)

    def _on_message(self, w: _Worker, msg: tuple[Any, ...]) -> None:
        if msg[0] in ("result", "bad"):
            if msg[0] == "result" and msg[2].get("images"):
                w.drawing.add(msg[1])
            if w.future is not None and not w.future.done():
                w.future.set_result(msg)
            w.job_id, w.future = None, None
            if not w.dead and self._idle is not None:
                self._idle.put_nowait(w)
        elif msg[0] == "images":
            w.drawing.discard(msg[1])
            if self.on_images is not None:
                self.on_images(msg[1], list(msg[2]))

    def _on_exit(self, w: _Worker) -> None:
        if w.dead and w not in self._workers:
            return
        w.dead = True
        self._release(w)
        w.process.join(0.5)  # its exit code, for the message
        if w.future is not None and not w.future.done():
            w.future.set_exception(WorkerDied(f"worker {w.index} stopped (exit code {w.process.exitcode}) while "
                                              f"inspecting frame {w.job_id}"))
        if self.on_images is not None:
            for frame_id in [*w.drawing, *([w.job_id] if w.job_id else [])]:
                self.on_images(frame_id, [])
        if not self._closing:
            log.warning("worker %d stopped (exit code %s); starting a new one", w.index, w.process.exitcode)
            task = asyncio.ensure_future(self._replace(w))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)

    async def _replace(self, old: _Worker) -> None:
        w = await asyncio.to_thread(self._spawn, old.index)
        try:
            await asyncio.to_thread(self._wait_ready, w, 300.0)
        except ServeError as exc:
            log.error("could not replace worker %d: %s", old.index, exc)
            self._release(w)
            return
        if self._closing:  # the service stopped meanwhile
            w.process.kill()
            self._release(w)
            return
        self._workers[self._workers.index(old)] = w
        self._listen(w)
        if self._idle is not None:
            self._idle.put_nowait(w)

    # ------------------------------------------------------------------------------------------------
    async def _take(self) -> _Worker:
        assert self._idle is not None  # attach() made it
        while True:
            w = await self._idle.get()
            if not w.dead:
                return w

    async def run(self, job: Job, timeout_s: float) -> tuple[tuple[Any, ...], float, float]:
        """Inspect ``job`` on the next idle worker: the worker's ``("result", ...)`` or ``("bad", ...)`` message,
        the ms it waited for the worker and the ms from sending it to the answer.

        Raises
        ------
        WorkerDied
            The worker ended while on this frame, or overran ``timeout_s`` and was stopped.
        Busy
            No worker became free within ``timeout_s``.
        """
        assert self._loop is not None  # attach() set it
        self.waiting += 1
        t_wait = time.perf_counter()
        try:
            w = await asyncio.wait_for(self._take(), timeout_s)
        except TimeoutError:
            raise Busy(f"no worker became free within {timeout_s:.0f} s ({self.alive} of {self.settings.workers} "
                       "running)", self.retry_after(self.waiting)) from None
        finally:
            self.waiting -= 1
        w.job_id, w.future = job.id, self._loop.create_future()
        fut = w.future
        t0 = time.perf_counter()
        try:  # the worker waits in recv(): it takes the frame at once
            w.conn.send(self._wire(w, job))
        except (BrokenPipeError, OSError):
            pass  # the reader thread sees the pipe close and fails the future
        try:
            msg = await asyncio.wait_for(asyncio.shield(fut), timeout_s)
        except TimeoutError:
            fut.cancel()
            w.process.kill()
            raise WorkerDied(f"frame {job.id}: the worker took longer than {timeout_s:.0f} s and was stopped"
                             ) from None
        self._durations.append(time.perf_counter() - t0)
        return msg, (t0 - t_wait) * 1000, (time.perf_counter() - t0) * 1000

    # ------------------------------------------------------------------------------------------------
    @property
    def busy(self) -> int:
        return sum(w.job_id is not None for w in self._workers if not w.dead)

    @property
    def alive(self) -> int:
        return sum(not w.dead and w.process.is_alive() for w in self._workers)

    def retry_after(self, waiting: int) -> int:
        """Seconds until a worker is likely free for one more frame, with ``waiting`` frames ahead of it."""
        per = statistics.median(self._durations) if self._durations else 1.0
        return max(1, math.ceil(per * (waiting + 1) / max(self.settings.workers, 1)))

    def describe(self) -> dict[str, Any]:
        info = self._workers[0].info if self._workers else {}
        return {"total": self.settings.workers, "alive": self.alive, "busy": self.busy,
                "writing_images": sum(len(w.drawing) for w in self._workers if not w.dead),
                "renderer": info.get("renderer"), "detector": info.get("detector"),
                "median_frame_s": round(statistics.median(self._durations), 3) if self._durations else None}

    def close(self, timeout_s: float = 5.0) -> None:
        """Ask every worker to stop, then stop the ones that do not within ``timeout_s``."""
        self._closing = True
        for w in self._workers:
            try:
                w.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        deadline = time.monotonic() + timeout_s
        for w in self._workers:
            w.process.join(max(deadline - time.monotonic(), 0.1))
            if w.process.is_alive():
                w.process.kill()
                w.process.join(1.0)
            w.dead = True
            if self._loop is not None and not self._loop.is_closed() and not w.conn.closed:
                self._loop.remove_reader(w.conn.fileno())
            w.conn.close()
            self._release(w)
