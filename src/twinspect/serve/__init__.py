"""The station service (``twinspect serve``): an HTTP service that keeps the twin warm.

The model, the renderer and the detector are loaded once per worker process (``worker.py``: one
:class:`~twinspect.inspect.Inspector`, one GL context each); the main process (``app.py``, FastAPI + uvicorn)
takes uploads (``upload.py``), orders the views of one scene (``service.py``), dispatches frames to the workers
(``pool.py``), stores every answer in SQLite before sending it (``store.py``) and pushes it to the live station
page (``page.py``, server-sent events). FastAPI and uvicorn are imported only here, by ``twinspect serve``.
"""

from twinspect.serve.settings import ServeSettings

__all__ = ["ServeSettings", "serve"]


def serve(settings: ServeSettings) -> None:
    """Start the service and block until it is stopped (see :func:`twinspect.serve.runner.run`)."""
    from twinspect.serve.runner import run

    run(settings)
