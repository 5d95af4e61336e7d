"""The live station page (``GET /``) and its server-sent events (``GET /events``).

The page shows the latest frame (banner, overlay with the defect crops beside it, the per-part table with the
defects first and the evidence in words) and the last N parts (a scene's views combined). Both panels are
rendered here with the report's macros and words (:mod:`twinspect.report.words`, ``_verdicts.html``): on a new
frame the server renders them once and sends them to every open page, which swaps them in without reloading.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from functools import lru_cache
from typing import Any

__all__ = ["Broadcaster", "render_panels", "render_page", "recent_parts"]


@lru_cache(maxsize=1)
def _env() -> Any:
    from jinja2 import ChoiceLoader, Environment, PackageLoader, select_autoescape

    loader = ChoiceLoader([PackageLoader("twinspect.serve", "templates"),
                           PackageLoader("twinspect.report", "templates")])
    return Environment(loader=loader, autoescape=select_autoescape())


class Broadcaster:
    """Fan-out of events to the open pages (one bounded queue each; a page that stops reading loses events)."""

    def __init__(self) -> None:
        self._queues: set[asyncio.Queue[str]] = set()
        self.closed = asyncio.Event()

    @property
    def listeners(self) -> int:
        return len(self._queues)

    def publish(self, event: str, data: dict[str, Any]) -> None:
        message = f"event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"
        for q in list(self._queues):
            if q.full():
                q.get_nowait()  # drop the oldest: the newest state is what a page must show
            q.put_nowait(message)

    async def stream(self, first: str | None = None, heartbeat_s: float = 15.0) -> AsyncIterator[str]:
        """The event stream of one page: ``first`` (the current state), then every event, with heartbeats."""
        q: asyncio.Queue[str] = asyncio.Queue(maxsize=16)
        self._queues.add(q)
        try:
            yield "retry: 1000\n\n"
            if first is not None:
                yield first
            while not self.closed.is_set():
                try:
                    yield await asyncio.wait_for(q.get(), heartbeat_s)
                except TimeoutError:
                    yield ": heartbeat\n\n"
        finally:
            self._queues.discard(q)


def _latest_view(record: dict[str, Any] | None) -> dict[str, Any] | None:
    from twinspect.report.words import banner_view, evidence_words, part_rows

    if record is None:
        return None
    links = record.get("links", {})
    by_part = {v["part_name"]: v for v in record["verdicts"]}
    crops = [{"src": src, "caption": evidence_words(by_part[part]) if part in by_part else part}
             for part, src in links.get("crops", {}).items()]
    total = record.get("timings_ms", {}).get("total")
    return {"id": record["id"], "seq": record.get("seq"), "scene": record.get("scene"), "view": record.get("view"),
            "time": str(record.get("received_at", ""))[11:19], "banner": banner_view(record["verdicts"]),
            "rows": part_rows(record["verdicts"]), "overlay": links.get("overlay"), "crops": crops,
            "pose": f"{record.get('pose_status')} ({record.get('pose_source')})", "reason": record.get("reason", ""),
            "ms": None if total is None else f"{float(total):.0f}"}


def recent_parts(records: list[dict[str, Any]], n: int) -> list[dict[str, Any]]:
    """The last ``n`` parts from answers newest first: a scene's views combined into one, a frame without a scene
    on its own."""
    from twinspect.report.words import banner_view, combine_views, evidence_words, ordered

    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in records:
        key = ("scene", r["scene"]) if r.get("scene") else ("frame", r["id"])
        if key not in groups and len(groups) >= n:
            continue
        groups.setdefault(key, []).append(r)
    out = []
    for (kind, name), rs in groups.items():
        combined = combine_views([r["verdicts"] for r in reversed(rs)])
        out.append({"label": f"scene {name}" if kind == "scene" else f"frame {name}", "views": len(rs),
                    "time": str(rs[0].get("received_at", ""))[11:19], "banner": banner_view(combined),
                    "href": f"/results/{rs[0]['id']}",
                    "defects": [evidence_words(v) for v in ordered(combined) if v["verdict"] not in ("ok", "unknown")]})
    return out


def render_panels(latest: dict[str, Any] | None, recent: list[dict[str, Any]], n: int) -> dict[str, str]:
    """The HTML of the two live panels, ``latest`` and ``recent``."""
    env = _env()
    return {"latest": env.get_template("latest.html").render(f=_latest_view(latest)),
            "recent": env.get_template("recent.html").render(items=recent_parts(recent, n), n=n)}


def render_page(latest: dict[str, Any] | None, recent: list[dict[str, Any]], n: int, title: str) -> str:
    """The whole station page (its panels as :func:`render_panels` makes them)."""
    from twinspect import __version__

    panels = render_panels(latest, recent, n)
    return _env().get_template("station.html").render(title=title, version=__version__,
                                                      seq=None if latest is None else latest.get("seq"), **panels)
