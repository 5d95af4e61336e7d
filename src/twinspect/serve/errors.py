"""Errors of the station service: each carries the HTTP status it is answered with (one line of JSON)."""

from __future__ import annotations

from twinspect.core.errors import TwinspectError

__all__ = ["ServeError", "BadRequest", "NotFound", "Busy", "WorkerDied"]


class ServeError(TwinspectError):
    """A request the service cannot answer with a result; answered ``{"error": message, "status": status}``."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = int(status)


class BadRequest(ServeError, ValueError):
    """The upload is missing a part, is not an image, has the wrong size, or a field does not parse (4xx)."""


class NotFound(ServeError, LookupError):
    """No such result or image (404)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, 404)


class Busy(ServeError):
    """The queue is full, or the worker inspecting the frame stopped: try again after ``retry_after`` s (503)."""

    def __init__(self, message: str, retry_after: int) -> None:
        super().__init__(message, 503)
        self.retry_after = max(int(retry_after), 1)


class WorkerDied(TwinspectError, RuntimeError):
    """A worker process ended (or was stopped after its time limit) while inspecting a frame."""
