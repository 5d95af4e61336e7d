"""Starting the station service: check the files, start the workers, open the store, listen (uvicorn)."""

from __future__ import annotations

import logging
import socket
import sys

from twinspect.core.errors import UsageError
from twinspect.serve.settings import ServeSettings

__all__ = ["run"]


def _socket(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise UsageError(f"cannot listen on {host}:{port}: {exc.strerror}") from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def run(settings: ServeSettings) -> None:
    """Serve until stopped (Ctrl-C / SIGTERM). Prints ``twinspect serve: listening on http://HOST:PORT`` on
    stderr once every worker is ready. Bad files and an occupied port raise before anything starts."""
    import uvicorn

    from twinspect.serve.app import create_app
    from twinspect.serve.pool import WorkerPool
    from twinspect.serve.settings import load_info
    from twinspect.serve.store import Store

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    info = load_info(settings)
    store = Store(settings.out, info.model_name, fsync=settings.fsync)
    sock = _socket(settings.host, settings.port)
    pool = WorkerPool(settings)
    try:
        pool.start()
        host, port = sock.getsockname()[:2]
        where = f"[{host}]" if ":" in host else host

        def ready() -> None:
            print(f"twinspect serve: listening on http://{where}:{port} ({info.model_name}, {settings.workers} "
                  f"worker{'s' * (settings.workers != 1)}, results in {settings.out})", file=sys.stderr, flush=True)

        app = create_app(settings, info, pool, store, on_ready=ready)
        config = uvicorn.Config(app, log_level="warning", access_log=False, timeout_graceful_shutdown=2,
                                lifespan="on")
        try:
            uvicorn.Server(config).run(sockets=[sock])
        except KeyboardInterrupt:  # Ctrl-C: uvicorn has shut down; it re-raises the signal as it leaves
            pass
    finally:
        pool.close()
        store.close()
        sock.close()
