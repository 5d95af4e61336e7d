"""Settings of ``twinspect serve`` and what the main process reads once at start (camera, model parts)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from twinspect.core.errors import UsageError

__all__ = ["ServeSettings", "ServiceInfo", "load_info"]


@dataclass(frozen=True)
class ServeSettings:
    """What ``twinspect serve`` was started with.

    Attributes
    ----------
    model, camera : Path
        ``assembly.json`` (or a mesh with ``mesh_unit``) and the BOP ``camera.json`` of the station.
    out : Path
        The store: ``results.sqlite`` and ``images/<frame id>/``.
    station : Path or None
        A teach-in from ``twinspect calibrate``.
    detector, renderer, method, mesh_unit : str
        As for ``twinspect inspect``.
    host, port : str, int
        Where to listen (port 0: any free port; the one taken is printed).
    workers : int
        Worker processes, each with its own Inspector (renderer, GL context, detector).
    queue : int
        Frames that may wait for a worker; more get 503 with ``Retry-After``.
    recent : int
        Parts (scenes, or frames without a scene) listed on the live page.
    images : bool
        Write the overlay, heatmaps and defect crops of each frame (after its answer).
    frame_timeout_s : float
        A worker still inspecting a frame after this long is stopped (the frame is answered 503, then unknown).
    fsync : bool
        Each answer's commit waits for the disk: answered frames survive a power loss too (a few ms per frame);
        without, they survive a crash of the service (see :class:`~twinspect.serve.store.Store`).
    """

    model: Path
    camera: Path
    out: Path
    station: Path | None = None
    detector: str = "plane"
    renderer: str = "moderngl"
    method: str = "twinspect"
    mesh_unit: str | None = None
    host: str = "127.0.0.1"
    port: int = 8400
    workers: int = 1
    queue: int = 8
    recent: int = 10
    images: bool = True
    frame_timeout_s: float = 120.0
    fsync: bool = False

    def __post_init__(self) -> None:
        for name, p in (("--model", self.model), ("--camera", self.camera), ("--station", self.station)):
            if p is not None and not Path(p).is_file():
                raise UsageError(f"{name} {p}: file not found")
        if self.method not in ("twinspect", "paper"):
            raise UsageError(f"--method must be twinspect or paper, got {self.method!r}")
        if self.workers < 1 or self.queue < 0 or self.recent < 1:
            raise UsageError(f"--workers must be >= 1, --queue >= 0 and --recent >= 1; got {self.workers}, "
                             f"{self.queue}, {self.recent}")
        if not 0 <= self.port <= 65535:
            raise UsageError(f"--port must be in 0..65535, got {self.port}")
        if self.frame_timeout_s <= 0:
            raise UsageError(f"frame_timeout_s must be > 0, got {self.frame_timeout_s}")

    def to_dict(self) -> dict[str, Any]:
        """Plain values (paths as strings), to hand to a worker process."""
        return {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ServeSettings:
        paths = ("model", "camera", "out", "station")
        values: dict[str, Any] = {k: (Path(v) if k in paths and v is not None else v) for k, v in d.items()}
        return cls(**values)


@dataclass(frozen=True)
class ServiceInfo:
    """Read once by the main process: the camera, its depth scale, the model's name and parts."""

    width: int
    height: int
    depth_scale: float | None
    model_name: str
    parts: tuple[tuple[int, str, str], ...]  # (index, name, type)


def load_info(settings: ServeSettings) -> ServiceInfo:
    """The camera and the model's parts; bad files raise their TwinspectError (one line on the command line)."""
    from twinspect.cad import load_model
    from twinspect.io.bop import read_camera_json

    intr, scale = read_camera_json(settings.camera)
    model = load_model(settings.model, unit=settings.mesh_unit)
    if settings.station is not None:
        from twinspect.inspect.station import read_station

        read_station(settings.station)
    return ServiceInfo(intr.width, intr.height, scale, model.name,
                       tuple((p.index, p.name, p.type) for p in model.parts))
