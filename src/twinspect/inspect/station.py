"""Teach-in on good parts: a station file with the station's sensor model and each part's residual bias and spread.

``twinspect calibrate`` inspects a few defect-free frames zero-shot and learns what a good part looks like at this
station: the depth sensor's figures (the median over the frames) and, per part, how far the frame's depth lies from
the twin (its bias: a CAD/calibration offset) and how much it scatters, and how far its colour is from the
nominal one. ``inspect --station`` then compares each part against its own good state: the twin's depth shifted
by the part's bias, the part's depth threshold from its spread, the colour tolerance from its good colour distance.
Without a station file the inspection stays zero-shot.
"""

from __future__ import annotations

import datetime as _dt
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from twinspect.core.errors import DataFormatError, TwinspectError
from twinspect.core.stats import median
from twinspect.render.base import Render
from twinspect.sensor.model import SensorModel

__all__ = ["PartStats", "Station", "read_station", "write_station", "learn_station"]

_MAD_TO_SIGMA = 1.4826
FORMAT_VERSION = "1.0"


@dataclass(frozen=True)
class PartStats:
    """A part's good state at the station.

    Attributes
    ----------
    depth_bias_mm : float
        Median of frame - twin depth over its judged pixels (negative: the real part is nearer than its CAD).
    depth_spread_mm : float
        Robust standard deviation of frame - twin about that median.
    delta_e_own : float or None
        Colour distance of the good part from its nominal colour (None when not measured).
    frames : int
        Good frames the part was measured in.
    """

    depth_bias_mm: float
    depth_spread_mm: float
    delta_e_own: float | None
    frames: int


@dataclass(frozen=True)
class Station:
    """A station file: the sensor model and the parts' good states (by part name)."""

    sensor: SensorModel
    parts: dict[str, PartStats]
    model: str
    frames: int

    def biased(self, render: Render, names: Sequence[str]) -> Render:
        """``render`` (of the model whose parts are ``names``) with each taught part's depth shifted by its learnt
        bias: the twin a frame of this station is compared with."""
        depth = render.depth_mm.copy()
        for i, n in enumerate(names):
            st = self.parts.get(n)
            if st is not None:
                depth[render.part_id == i] += np.float32(st.depth_bias_mm)
        return Render(render.rgb, depth, render.part_id)

    def thresholds_mm(self, names: Sequence[str], noise_k: float, floor_mm: float) -> dict[int, float]:
        """Depth threshold per part index: ``noise_k`` times its learnt spread, at least ``floor_mm``."""
        out = {}
        for i, n in enumerate(names):
            st = self.parts.get(n)
            if st is not None:
                out[i] = max(floor_mm, noise_k * st.depth_spread_mm)
        return out


class _PartSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    depth_bias_mm: float = Field(allow_inf_nan=False)
    depth_spread_mm: float = Field(ge=0, allow_inf_nan=False)
    delta_e_own: float | None = Field(default=None, ge=0, allow_inf_nan=False)
    frames: int = Field(ge=1)


class _StationSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    format_version: str = FORMAT_VERSION
    model: str
    frames: int = Field(ge=1)
    created: str = ""
    sensor: dict[str, Any]
    parts: dict[str, _PartSpec]


def read_station(path: str | os.PathLike[str]) -> Station:
    """Read a station file written by :func:`write_station` (``twinspect calibrate``).

    Raises
    ------
    DataFormatError
        Missing or malformed file, or a field out of range (the message names it).
    """
    from twinspect.io.atomic import read_json

    path = Path(path)
    data = read_json(path)
    try:
        spec = _StationSpec.model_validate(data)
        sensor = SensorModel.from_dict(spec.sensor, source="station")
    except ValidationError as exc:
        err = exc.errors()[0]
        raise DataFormatError(f"{path}: {'.'.join(str(x) for x in err['loc'])}: {err['msg']}") from None
    except TwinspectError as exc:
        raise DataFormatError(f"{path}: {exc}") from None
    parts = {n: PartStats(p.depth_bias_mm, p.depth_spread_mm, p.delta_e_own, p.frames) for n, p in spec.parts.items()}
    return Station(sensor, parts, spec.model, spec.frames)


def write_station(station: Station, path: str | os.PathLike[str]) -> Path:
    """Write ``station`` as JSON atomically."""
    from twinspect.io.atomic import write_json

    data = {"format_version": FORMAT_VERSION, "model": station.model, "frames": station.frames,
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "sensor": station.sensor.to_dict(),
            "parts": {n: {"depth_bias_mm": round(p.depth_bias_mm, 4), "depth_spread_mm": round(p.depth_spread_mm, 4),
                          "delta_e_own": None if p.delta_e_own is None else round(p.delta_e_own, 3),
                          "frames": p.frames} for n, p in station.parts.items()}}
    return write_json(path, data)


def _median_sensor(sensors: list[SensorModel]) -> SensorModel:
    def med(name: str) -> float:
        return float(median([getattr(s, name) for s in sensors]))

    lo = float(np.min([s.range_mm[0] for s in sensors]))
    hi = float(np.max([s.range_mm[1] for s in sensors]))
    return SensorModel(med("noise_mm"), med("noise_exponent"), med("step_mm"), med("step_exponent"), med("ref_mm"),
                       med("dropout_fraction"), int(median([s.bleed_px for s in sensors])), (lo, hi), "station")


def learn_station(results: Sequence[Any], model_name: str, part_names: Sequence[str]) -> Station:
    """A station from the inspection results (:class:`~twinspect.inspect.pipeline.InspectionResult`) of good
    frames: their sensor models' median, and per part the median bias, spread and colour distance.

    Raises
    ------
    TwinspectError
        When no frame had a pose, or a frame shows a defect (a teach-in needs good parts).
    """
    good = [r for r in results if r.pose is not None and r.comparison is not None and r.sensor is not None]
    if not good:
        raise TwinspectError("calibrate: no good frame had a pose; check the frames, camera and model")
    for k, r in enumerate(good):
        bad = [f"{v.part_name}: {v.verdict}" for v in r.defects]
        if bad:
            raise TwinspectError(f"calibrate: good frame {k} shows defects ({', '.join(bad)}); teach in on good "
                                 "parts only")
    biases: dict[int, list[float]] = {}
    spreads: dict[int, list[float]] = {}
    colours: dict[int, list[float]] = {}
    for r in good:
        c = r.comparison
        signed = c.depth.signed_mm
        for p in range(len(part_names)):
            m = (c.judged_part_id == p) & c.usable
            v = signed[m]
            v = v[np.isfinite(v)]
            if len(v) >= 30:
                med = float(median(v))
                biases.setdefault(p, []).append(med)
                spreads.setdefault(p, []).append(_MAD_TO_SIGMA * float(median(np.abs(v - med))))
            de = r.verdicts[p].evidence.get("delta_e_own")
            if de is not None and np.isfinite(de):
                colours.setdefault(p, []).append(float(de))
    parts = {}
    for p, b in biases.items():
        de = colours.get(p)
        parts[part_names[p]] = PartStats(float(median(b)), float(median(spreads[p])),
                                         None if not de else float(median(de)), len(b))
    return Station(_median_sensor([r.sensor for r in good]), parts, model_name, len(good))
