"""Where a dataset's scenes run: here, one after the other (``local``), or as Ray tasks (``ray``).

A scene is the unit of work for both commands that take ``--executor``: ``inspect --dataset`` inspects a scene's
views together and ``synth`` renders a scene's views together. With ``ray`` every worker is an actor that builds
its state once (the ``Inspector``: model, renderer, detector) and takes scene after scene; the driver keeps the
run manifest and the progress bar, so what the output folder holds is exactly what a local run writes. Actors
and tasks are retried when their process dies (a killed worker, a lost node): a scene is written atomically and
deterministically, so a retried scene gives the same files.

Ray is imported only here and only when ``ray`` is chosen; without a cluster address a local Ray instance with
``workers`` CPUs is started for the run and stopped after it.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

from twinspect.core.errors import ConfigError

__all__ = ["EXECUTORS", "check_executor", "ray_session", "run_unordered"]

EXECUTORS = ("local", "ray")


def check_executor(executor: str, workers: int) -> None:
    """Raise :class:`ConfigError` for an unknown executor or fewer than one worker."""
    if executor not in EXECUTORS:
        raise ConfigError(f"executor must be one of {', '.join(EXECUTORS)}, got {executor!r}")
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ConfigError(f"workers must be an integer >= 1, got {workers!r}")


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise ConfigError("--executor ray needs Ray: pip install 'twinspect[distributed]'") from None
    return ray


@contextmanager
def ray_session(workers: int, address: str | None = None) -> Iterator[Any]:
    """The ``ray`` module, connected: to ``address`` (or ``RAY_ADDRESS``) when given, else to a local instance
    with ``workers`` CPUs started for the duration; an instance already initialised in this process is used as
    it is."""
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        address = address or os.environ.get("RAY_ADDRESS")
        opts: dict[str, Any] = {"address": address} if address else {"num_cpus": workers, "include_dashboard": False}
        ray.init(log_to_driver=False, configure_logging=False, **opts)
        started = True
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


class _Worker:
    """A Ray actor: ``make()`` once (e.g. an ``Inspector``), then ``work(state, item)`` per item."""

    def __init__(self, make: Callable[[], Any] | None) -> None:
        self._state = make() if make is not None else None

    def run(self, work: Callable[[Any, Any], Any], key: Any, item: Any) -> tuple[Any, Any]:
        return key, work(self._state, item)

    def pid(self) -> int:
        return os.getpid()


def run_unordered(items: Sequence[tuple[Any, Any]], work: Callable[[Any, Any], Any], workers: int,
                  make: Callable[[], Any] | None = None, address: str | None = None,
                  stop: Callable[[], bool] = lambda: False) -> Iterable[tuple[Any, Any]]:
    """Run ``work(state, item)`` for every ``(key, item)`` on ``workers`` Ray actors; yield ``(key, result)`` as
    they finish (in any order).

    ``make`` (picklable, called once per actor) builds the actor's state; ``work`` must be a picklable top-level
    function. An actor whose process dies is restarted and its item retried. Once ``stop()`` is true no further
    item is handed out; the items in work are finished and yielded, then the iteration ends.
    """
    with ray_session(workers, address) as ray:
        actor_cls = ray.remote(num_cpus=1, max_restarts=-1, max_task_retries=-1)(_Worker)
        actors = [actor_cls.remote(make) for _ in range(max(1, min(workers, len(items))))]
        try:
            yield from _drive(ray, actors, list(items), work, stop)
        finally:  # also when the caller stops early or an item failed: no actor outlives the run on a cluster
            for actor in actors:
                ray.kill(actor, no_restart=True)


def _drive(ray: Any, actors: list[Any], items: list[tuple[Any, Any]], work: Callable[[Any, Any], Any],
           stop: Callable[[], bool]) -> Iterator[tuple[Any, Any]]:
    """Keep every actor busy with the next item; yield the results as they come."""
    pending = items[::-1]
    running: dict[Any, Any] = {}
    for actor in actors:
        if pending:
            key, item = pending.pop()
            running[actor.run.remote(work, key, item)] = actor
    while running:
        done, _ = ray.wait(list(running), num_returns=1)
        actor = running.pop(done[0])
        try:
            result = ray.get(done[0])
        except ray.exceptions.RayTaskError as exc:  # the item's own error (bad data), not a lost worker
            cause = getattr(exc, "cause", None)
            if isinstance(cause, Exception):
                raise cause from None
            raise
        if pending and not stop():
            key, item = pending.pop()
            running[actor.run.remote(work, key, item)] = actor
        yield result
