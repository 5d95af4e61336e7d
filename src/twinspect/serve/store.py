"""The result store of the station service: SQLite in WAL mode, one row per frame and one per part.

``DIR/results.sqlite`` holds every answered frame (the answer's JSON as sent), its parts (verdict, score, the
evidence and the evidence in words, for queries such as "every misplaced coil_08 this week"), and the object's
place in the world per scene (so the next view of a scene starts from it, also after a restart). A frame is
committed before its answer is sent: an answered frame survives a crash of the service (WAL,
``synchronous=NORMAL``: the commit is in the operating system's hands when the answer goes out), and with ``fsync``
(``synchronous=FULL``: each commit waits for the disk, a few ms) also a crash of the machine or a power loss; a frame id
is stored once (``UNIQUE``). Images lie beside it in ``DIR/images/<frame id>/``.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from twinspect.core.errors import DataFormatError

__all__ = ["Store", "SCHEMA_VERSION"]

SCHEMA_VERSION = "1"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS frames (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    scene TEXT,
    received_at REAL NOT NULL,
    answered_at REAL NOT NULL,
    banner TEXT NOT NULL,
    pose_status TEXT NOT NULL,
    record TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS frames_scene ON frames (scene, seq);
CREATE INDEX IF NOT EXISTS frames_time ON frames (received_at);
CREATE TABLE IF NOT EXISTS parts (
    frame_seq INTEGER NOT NULL REFERENCES frames (seq),
    part_index INTEGER NOT NULL,
    part_name TEXT NOT NULL,
    part_type TEXT NOT NULL,
    verdict TEXT NOT NULL,
    score REAL NOT NULL,
    words TEXT NOT NULL,
    evidence TEXT NOT NULL,
    PRIMARY KEY (frame_seq, part_index)
);
CREATE INDEX IF NOT EXISTS parts_verdict ON parts (part_name, verdict);
CREATE TABLE IF NOT EXISTS scenes (scene TEXT PRIMARY KEY, model_to_world TEXT NOT NULL);
"""


class Store:
    """The SQLite store; thread-safe. Writes go through one connection behind a lock; reads use a second
    connection (WAL readers do not wait for the writer).

    Parameters
    ----------
    out : Path
        The service's folder; ``results.sqlite`` is created there.
    model_name : str
        The assembly served; a store written for another model is refused.
    fsync : bool
        Wait for the disk on every commit (``synchronous=FULL``): an answered frame also survives a power loss.
        Without (``synchronous=NORMAL``) it survives a crash of the service, not one of the machine.
    """

    def __init__(self, out: Path, model_name: str, fsync: bool = False) -> None:
        self.fsync = bool(fsync)
        self.path = Path(out) / "results.sqlite"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock, self._read_lock = threading.Lock(), threading.Lock()
        try:
            self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(f"PRAGMA synchronous={'FULL' if self.fsync else 'NORMAL'}")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(_SCHEMA)
            self._reader = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        except sqlite3.DatabaseError as exc:
            raise DataFormatError(f"{self.path}: not a usable SQLite store ({exc})") from None
        self._check_meta(model_name)
        with self._lock:  # the first write makes the WAL file: not in the first answer's time
            self._db.execute("INSERT OR REPLACE INTO meta VALUES ('opened_at', ?)", (repr(time.time()),))

    def _check_meta(self, model_name: str) -> None:
        with self._lock:
            meta = dict(self._db.execute("SELECT key, value FROM meta").fetchall())
            if not meta:
                self._db.executemany("INSERT INTO meta VALUES (?, ?)",
                                     [("schema", SCHEMA_VERSION), ("model", model_name)])
                return
        if meta.get("schema") != SCHEMA_VERSION:
            raise DataFormatError(f"{self.path}: store schema {meta.get('schema')!r}, expected {SCHEMA_VERSION!r}")
        if meta.get("model") != model_name:
            raise DataFormatError(f"{self.path}: holds results of model {meta.get('model')!r}, but this service "
                                  f"inspects {model_name!r}; give another --out")

    def close(self) -> None:
        with self._lock, self._read_lock:
            self._reader.close()
            self._db.close()

    # ------------------------------------------------------------------------------------------------
    def put(self, record: dict[str, Any], parts: list[dict[str, Any]], received_at: float) -> tuple[int, bool]:
        """Commit one frame (``record``: the answer, with ``id``, ``scene``, ``banner``, ``pose_status``) and its
        ``parts`` (``part_index``, ``part_name``, ``part_type``, ``verdict``, ``score``, ``words``, ``evidence``).

        Returns its sequence number and whether it was new (False: the id was stored before, nothing written).
        """
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                cur = self._db.execute(
                    "INSERT INTO frames (id, scene, received_at, answered_at, banner, pose_status, record) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT (id) DO NOTHING",
                    (record["id"], record.get("scene"), received_at, time.time(), record["banner"],
                     record["pose_status"], json.dumps(record, separators=(",", ":"))))
                if cur.rowcount == 0:
                    self._db.execute("ROLLBACK")
                    row = self._db.execute("SELECT seq FROM frames WHERE id = ?", (record["id"],)).fetchone()
                    return int(row[0]), False
                seq = int(cur.lastrowid or 0)
                self._db.executemany(
                    "INSERT INTO parts VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    [(seq, int(p["part_index"]), p["part_name"], p["part_type"], p["verdict"], float(p["score"]),
                      p["words"], json.dumps(p["evidence"], separators=(",", ":"))) for p in parts])
                self._db.execute("COMMIT")
            except BaseException:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise
            return seq, True

    def set_scene_pose(self, scene: str, model_to_world: dict[str, list[float]]) -> None:
        """Where the object of ``scene`` lies in the world (``R``, ``t_mm``), from its first view with a pose."""
        with self._lock:
            self._db.execute("INSERT INTO scenes VALUES (?, ?) ON CONFLICT (scene) DO NOTHING",
                             (scene, json.dumps(model_to_world)))

    def scene_state(self, scene: str) -> tuple[dict[str, list[float]] | None, int]:
        """The object's place in the world of ``scene`` (None before a view had a pose) and its views so far."""
        with self._read_lock:
            row = self._reader.execute("SELECT model_to_world FROM scenes WHERE scene = ?", (scene,)).fetchone()
            n = self._reader.execute("SELECT count(*) FROM frames WHERE scene = ?", (scene,)).fetchone()[0]
        return (None if row is None else json.loads(row[0])), int(n)

    # ------------------------------------------------------------------------------------------------
    @staticmethod
    def _record(row: tuple[int, str]) -> dict[str, Any]:
        return {**json.loads(row[1]), "seq": int(row[0])}

    def get(self, frame_id: str) -> dict[str, Any] | None:
        """The stored answer of ``frame_id`` (with its ``seq``), or None."""
        with self._read_lock:
            row = self._reader.execute("SELECT seq, record FROM frames WHERE id = ?", (frame_id,)).fetchone()
        return None if row is None else self._record(row)

    def since(self, seq: int | None = None, after_time: float | None = None, limit: int = 100
              ) -> list[dict[str, Any]]:
        """Answers after sequence number ``seq`` or received after ``after_time`` (unix s), oldest first."""
        with self._read_lock:
            if after_time is not None:
                rows = self._reader.execute("SELECT seq, record FROM frames WHERE received_at > ? ORDER BY seq LIMIT ?",
                                        (after_time, limit)).fetchall()
            else:
                rows = self._reader.execute("SELECT seq, record FROM frames WHERE seq > ? ORDER BY seq LIMIT ?",
                                        (seq or 0, limit)).fetchall()
        return [self._record(r) for r in rows]

    def latest(self, n: int) -> list[dict[str, Any]]:
        """The last ``n`` answers, newest first."""
        with self._read_lock:
            rows = self._reader.execute("SELECT seq, record FROM frames ORDER BY seq DESC LIMIT ?", (n,)).fetchall()
        return [self._record(r) for r in rows]

    def count(self) -> int:
        with self._read_lock:
            return int(self._reader.execute("SELECT count(*) FROM frames").fetchone()[0])
