"""Error types of twinspect.

Every error that bad input can cause is a :class:`TwinspectError` subclass whose message names
the offending file or field, what was expected and what came.
"""

from __future__ import annotations

__all__ = [
    "TwinspectError",
    "CameraError",
    "PoseError",
    "FrameError",
    "DataFormatError",
    "ModelError",
    "RenderError",
    "BackendUnavailableError",
    "AnnotationError",
    "DetectionError",
    "RegistrationError",
    "ConfigError",
    "UsageError",
]


class TwinspectError(Exception):
    """Base class of every error twinspect raises on purpose."""


class CameraError(TwinspectError, ValueError):
    """Camera intrinsics are malformed (shape, sign, size)."""


class PoseError(TwinspectError, ValueError):
    """A pose is not a rigid transform (R not a rotation, wrong shape, non-finite)."""


class FrameError(TwinspectError, ValueError):
    """An RGB-D frame is malformed (dtype, shape, size mismatch with the camera, NaN depth)."""


class DataFormatError(TwinspectError, ValueError):
    """A file on disk does not follow its format (BOP JSON, PNG, ...)."""


class ModelError(TwinspectError, ValueError):
    """A CAD model or assembly file is missing, empty or invalid."""


class RenderError(TwinspectError, RuntimeError):
    """The renderer failed or was asked something it cannot do."""


class BackendUnavailableError(TwinspectError, ImportError):
    """An optional backend was requested but its dependency is not installed."""


class AnnotationError(TwinspectError, ValueError):
    """A defect annotation file does not validate."""


class DetectionError(TwinspectError, ValueError):
    """A detector could not be loaded or was given unusable input."""


class RegistrationError(TwinspectError, ValueError):
    """Pose estimation or refinement was given unusable input."""


class ConfigError(TwinspectError, ValueError):
    """A setting of a config object (ICPConfig, CompareConfig, ...) is out of its range or of the wrong kind."""


class UsageError(TwinspectError):
    """A command line was used wrongly (missing or contradicting options); the CLI exits with ``exit_code``."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = int(exit_code)
