"""The run manifest of a resumable run (``OUT/manifest.json``): what made the output, and what is finished.

It records the input's identity (a digest of the dataset's ``camera.json``, ``dataset_info.json`` and the list
of its scene folders), the settings that shape the output (a digest of them, and the settings themselves for
people to read), and for each finished unit of work (a scene) the digest of its inputs and the SHA-256 of every
file it wrote. A unit counts as done only when its entry matches the current inputs and settings and every file
is still there with its checksum; anything else (missing, empty, corrupt, made under other settings) is redone.
The manifest is rewritten atomically after every unit, so a killed run loses at most the unit in progress.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from twinspect.core.errors import DataFormatError
from twinspect.io.atomic import OutputError, write_json
from twinspect.io.jsonio import load_json

__all__ = ["MANIFEST_FILE", "RunManifest", "file_sha256", "digest", "dataset_identity", "folder_digest"]

MANIFEST_FILE = "manifest.json"
_FORMAT = "twinspect run manifest"
_VERSION = 1
_CHUNK = 1 << 20


def file_sha256(path: str | os.PathLike[str]) -> str:
    """SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def digest(obj: Any) -> str:
    """SHA-256 (hex) of a JSON-ready value, keys sorted (the same value always gives the same digest)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def _file_entry(path: Path, root: Path) -> list[Any]:
    """``[name relative to root, sha256]`` of a file, or ``[name, None]`` when there is none."""
    return [path.relative_to(root).as_posix(), file_sha256(path) if path.is_file() else None]


def dataset_identity(dataset: str | os.PathLike[str], scene_names: Iterable[str]) -> dict[str, Any]:
    """Identity of a dataset: the digest of ``camera.json``, ``dataset_info.json`` and its scene folder names.

    Returns
    -------
    dict
        ``{"path", "sha256", "n_scenes"}``; only ``sha256`` decides whether two datasets are the same (a moved or
        copied dataset keeps its identity).
    """
    root = Path(dataset)
    names = sorted(scene_names)
    parts = [_file_entry(root / f, root) for f in ("camera.json", "dataset_info.json")]
    return {"path": str(root), "sha256": digest({"files": parts, "scenes": names}), "n_scenes": len(names)}


def folder_digest(folder: str | os.PathLike[str], files: Iterable[str], subfolders: Iterable[str]) -> str:
    """Digest of a unit's inputs: the bytes of the small ``files`` and the names and sizes of everything in
    ``subfolders`` (images: a changed, added or removed image changes the digest without reading it)."""
    root = Path(folder)
    entries: list[Any] = [_file_entry(root / f, root) for f in files]
    for sub in subfolders:
        d = root / sub
        listing = sorted(d.iterdir()) if d.is_dir() else []
        entries.append([sub, [[p.name, p.stat().st_size] for p in listing if p.is_file()]])
    return digest(entries)


class RunManifest:
    """``OUT/manifest.json`` of a resumable run (see the module docstring).

    Parameters
    ----------
    out : path
        The output folder.
    identity : dict
        :func:`dataset_identity` of the input.
    settings : dict
        JSON-ready settings that shape the output.
    """

    def __init__(self, out: str | os.PathLike[str], identity: dict[str, Any], settings: dict[str, Any]) -> None:
        self.out = Path(out)
        self.path = self.out / MANIFEST_FILE
        self.identity = identity
        self.settings = settings
        self.settings_sha256 = digest(settings)
        self.units: dict[str, dict[str, Any]] = {}

    @classmethod
    def open(cls, out: str | os.PathLike[str], identity: dict[str, Any], settings: dict[str, Any],
             resume: bool = True) -> RunManifest:
        """The manifest of ``out`` for this input and these settings; the recorded units are kept for resuming.

        Raises
        ------
        OutputError
            When ``out`` holds the output of another dataset (whatever ``resume``).
        DataFormatError
            When the manifest cannot be read and ``resume`` is set (``resume=False`` starts a new one).
        """
        manifest = cls(out, identity, settings)
        if not manifest.path.exists():
            return manifest
        try:
            old = load_json(manifest.path, what="run manifest")
            if not isinstance(old, dict) or old.get("format") != _FORMAT or old.get("version") != _VERSION:
                raise DataFormatError(f"{manifest.path}: not a version-{_VERSION} twinspect run manifest")
            units, old_id = old.get("units"), old.get("dataset", {}).get("sha256")
            if not isinstance(units, dict) or not isinstance(old_id, str):
                raise DataFormatError(f"{manifest.path}: 'units' or 'dataset.sha256' missing or malformed")
        except DataFormatError as exc:
            if resume:
                raise DataFormatError(f"{exc}; pass --no-resume to redo the run and write a new one") from None
            return manifest
        if old_id != identity["sha256"]:
            was = old.get("dataset", {}).get("path")
            raise OutputError(
                f"{out}: holds the output of another dataset ({was}, id {old_id[:12]}), not of {identity['path']} "
                f"(id {identity['sha256'][:12]}); choose another output folder or delete this one")
        manifest.units = {k: v for k, v in units.items() if isinstance(v, dict)}
        return manifest

    def is_done(self, name: str, inputs: str) -> bool:
        """Whether unit ``name`` was finished from these inputs, under these settings, and all its files are intact."""
        entry = self.units.get(name)
        if entry is None or entry.get("inputs") != inputs or entry.get("settings") != self.settings_sha256:
            return False
        files = entry.get("files")
        if not isinstance(files, dict) or not files:
            return False
        for rel, sha in files.items():
            path = self.out / rel
            if not path.is_file() or path.stat().st_size == 0 or file_sha256(path) != sha:
                return False
        return True

    def record(self, name: str, inputs: str, files: Iterable[str | os.PathLike[str]]) -> None:
        """Mark unit ``name`` finished with ``files`` (checksummed now); delete the files its previous entry
        listed that this one does not (e.g. images of a run with images, redone without); save atomically."""
        new = {Path(p).resolve().relative_to(self.out.resolve()).as_posix(): file_sha256(p) for p in files}
        old = self.units.get(name, {}).get("files", {})
        for rel in sorted(set(old) - set(new)) if isinstance(old, dict) else ():
            stale = self.out / rel
            if stale.is_file() and not Path(rel).is_absolute() and ".." not in Path(rel).parts:
                try:
                    stale.unlink()
                    if stale.parent != self.out and not any(stale.parent.iterdir()):
                        stale.parent.rmdir()
                except OSError as exc:
                    raise OutputError(f"{stale}: cannot remove this file of an earlier run: {exc.strerror}") from None
        self.units[name] = {"inputs": inputs, "settings": self.settings_sha256, "files": dict(sorted(new.items()))}
        self.save()

    def to_dict(self) -> dict[str, Any]:
        """The JSON content of ``manifest.json``."""
        return {"format": _FORMAT, "version": _VERSION, "dataset": self.identity, "settings": self.settings,
                "settings_sha256": self.settings_sha256, "units": dict(sorted(self.units.items()))}

    def save(self) -> Path:
        """Write ``manifest.json`` atomically."""
        return write_json(self.path, self.to_dict(), indent=1)
