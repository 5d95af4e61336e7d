"""The HTTP interface of the station service (FastAPI): routes, and every error as one line of JSON.

``POST /inspect`` answers a frame; ``GET /results/{id}``, ``GET /results?since=...`` read the store;
``GET /results/{id}/images/{name}`` serves a frame's images; ``GET /health``; ``GET /`` is the live station page
and ``GET /events`` its server-sent events. Errors are ``{"error": "...", "status": N}``: 4xx for a bad request,
404 for what is not stored, 503 with ``Retry-After`` when the queue is full.
"""

from __future__ import annotations

import asyncio
import datetime as _dt
import json
import logging
import re
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import Request  # this module is imported by ``twinspect serve`` only (FastAPI resolves the annotation)

from twinspect.serve.errors import BadRequest, Busy, NotFound, ServeError
from twinspect.serve.pool import WorkerPool
from twinspect.serve.settings import ServeSettings, ServiceInfo
from twinspect.serve.store import Store

__all__ = ["create_app"]

_IMAGE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*\.(png|jpg|tif|bmp)$")
_MEDIA = {"png": "image/png", "jpg": "image/jpeg", "tif": "image/tiff", "bmp": "image/bmp"}


def _json(obj: Any, status: int = 200, headers: dict[str, str] | None = None) -> Any:
    from starlette.responses import Response

    return Response(json.dumps(obj, separators=(",", ":")), status, headers, media_type="application/json")


def _error(message: str, status: int, headers: dict[str, str] | None = None) -> Any:
    return _json({"error": " ".join(str(message).split()), "status": status}, status, headers)


def _since(value: str | None) -> tuple[int | None, float | None]:
    """``since`` as a sequence number or an ISO 8601 time (naive times are UTC)."""
    if value is None or value == "":
        return 0, None
    if value.isdigit():
        return int(value), None
    try:
        t = _dt.datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError:
        raise BadRequest(f"since must be a sequence number or an ISO 8601 time, got {value[:40]!r}", 422) from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=_dt.timezone.utc)
    return None, t.timestamp()


def _handlers(app: Any) -> None:
    from fastapi.exceptions import RequestValidationError
    from starlette.exceptions import HTTPException as StarletteHTTPException

    @app.exception_handler(ServeError)
    async def serve_error(request: Any, exc: ServeError) -> Any:
        headers = {"Retry-After": str(exc.retry_after)} if isinstance(exc, Busy) else None
        return _error(str(exc), exc.status, headers)

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Any, exc: RequestValidationError) -> Any:
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(x) for x in first.get("loc", ()))
        return _error(f"{where}: {first.get('msg', 'invalid request')}", 422)

    @app.exception_handler(Exception)
    async def unexpected(request: Any, exc: Exception) -> Any:  # a bug: still one line of JSON, logged in full
        logging.getLogger(__name__).error("%s %s failed", request.method, request.url.path, exc_info=exc)
        return _error(f"internal error: {type(exc).__name__}: {exc}", 500)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Any, exc: StarletteHTTPException) -> Any:
        text = exc.detail if exc.status_code != 404 else f"no such path: {request.method} {request.url.path}"
        return _error(str(text), exc.status_code, getattr(exc, "headers", None))


def _routes(app: Any, info: ServiceInfo, settings: ServeSettings) -> None:
    from starlette.background import BackgroundTask
    from starlette.responses import FileResponse, HTMLResponse, StreamingResponse

    from twinspect.serve.page import render_page
    from twinspect.serve.upload import check_id, read_upload

    @app.post("/inspect")
    async def inspect(request: Request) -> Any:
        received, t0 = time.time(), time.perf_counter()
        upload = await read_upload(request, info)
        service = request.app.state.service
        record, resent = await service.inspect(upload, received, (time.perf_counter() - t0) * 1000)
        if resent:
            return _json(record, headers={"Twinspect-Resent": "true"})
        response = _json(record)
        response.background = BackgroundTask(service.publish, record)  # the live page, after the answer is sent
        return response

    @app.get("/results/{frame_id}")
    async def result(frame_id: str, request: Request) -> Any:
        record = await asyncio.to_thread(request.app.state.service.store.get, check_id(frame_id, "frame id"))
        if record is None:
            raise NotFound(f"no result for frame {frame_id!r}")
        return _json(record)

    @app.get("/results")
    async def results(request: Request, since: str | None = None, limit: int = 100) -> Any:
        if not 1 <= limit <= 1000:
            raise BadRequest(f"limit must be in 1..1000, got {limit}", 422)
        seq, after = _since(since)
        rows = await asyncio.to_thread(request.app.state.service.store.since, seq, after, limit + 1)
        more = len(rows) > limit
        rows = rows[:limit]
        return _json({"results": rows, "last_seq": rows[-1]["seq"] if rows else seq, "more": more})

    @app.get("/results/{frame_id}/images/{name}")
    async def image(frame_id: str, name: str, request: Request) -> Any:
        service = request.app.state.service
        check_id(frame_id, "frame id")
        if not _IMAGE_NAME.match(name):
            raise BadRequest(f"image name must be like overlay.png, got {name[:60]!r}")
        path = settings.out / "images" / frame_id / name
        if not path.is_file():
            await service.images_ready(frame_id, 15.0)
        if not path.is_file():
            raise NotFound(f"frame {frame_id!r} has no image {name!r} (not stored, or the service stopped before "
                           "writing it)")
        return FileResponse(path, media_type=_MEDIA[name.rsplit(".", 1)[1]],
                            headers={"Cache-Control": "max-age=86400, immutable"})

    @app.get("/health")
    async def health(request: Request) -> Any:
        return _json(await asyncio.to_thread(request.app.state.service.health))

    @app.get("/")
    async def page(request: Request) -> Any:
        latest = list(request.app.state.service.recent)
        return HTMLResponse(render_page(latest[0] if latest else None, latest, settings.recent,
                                        f"{info.model_name}, {info.width}x{info.height}"))

    @app.get("/events")
    async def events(request: Request) -> Any:
        from twinspect.serve.page import render_panels

        service = request.app.state.service
        latest = list(service.recent)
        first = None
        if latest:
            state = {"id": latest[0]["id"], "seq": latest[0]["seq"], "banner": latest[0]["banner"],
                     **render_panels(latest[0], latest, settings.recent)}
            first = f"event: state\ndata: {json.dumps(state, separators=(',', ':'))}\n\n"
        return StreamingResponse(service.events.stream(first), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})


def _warm_up(service: Any) -> None:
    """What the first request would otherwise pay for: imports, template compilation, the store's first read."""
    import twinspect.pose.pose_file  # noqa: F401 (parses the pose field)
    import twinspect.report.words  # noqa: F401
    from twinspect.serve.page import render_page

    render_page(None, [], service.settings.recent, "")
    service.store.count()


def create_app(settings: ServeSettings, info: ServiceInfo, pool: WorkerPool, store: Store,
               on_ready: Any = None) -> Any:
    """The FastAPI app over a started :class:`WorkerPool` and an open :class:`Store`.

    ``on_ready()`` is called once the app serves (the command line prints where it listens).
    """
    import python_multipart  # noqa: F401 (Starlette imports it on the first upload; do it before)
    from fastapi import FastAPI

    from twinspect import __version__
    from twinspect.serve.service import Service

    @asynccontextmanager
    async def lifespan(app: Any) -> AsyncIterator[None]:
        service = Service(settings, info, pool, store)
        pool.attach(asyncio.get_running_loop())
        app.state.service = service
        await asyncio.to_thread(_warm_up, service)
        if on_ready is not None:
            on_ready()
        try:
            yield
        finally:  # uvicorn ends the process with the signal that stopped it: close here, not after run()
            service.events.closed.set()
            pool.close()  # on the loop: it stops reading the workers' pipes
            store.close()

    app = FastAPI(title="twinspect station service", version=__version__, lifespan=lifespan, docs_url="/docs",
                  redoc_url=None)
    _handlers(app)
    _routes(app, info, settings)
    return app
