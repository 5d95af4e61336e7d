"""Atomic file writes: write to a temporary file beside the target, then rename over it.

A write that cannot happen (the target folder is a file, lies under a file, is read-only or the disk is full)
raises :class:`OutputError` naming the path. Temporary files are named ``.NAME.XXXXXXXX.tmp``; a process
killed mid-write leaves one behind, which :func:`remove_stale_temp_files` clears at the start of a run.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from twinspect.core.errors import TwinspectError
from twinspect.io.jsonio import load_json

__all__ = [
    "OutputError",
    "atomic_write_bytes",
    "atomic_write_text",
    "write_json",
    "read_json",
    "prepare_output_dir",
    "remove_stale_temp_files",
    "TEMP_GLOB",
]

TEMP_GLOB = ".*.tmp"
"""Pattern of the temporary files of :func:`atomic_write_bytes`."""


class OutputError(TwinspectError, OSError):
    """An output cannot be written: its folder is a file, lies under a file, is not writable, or the disk is full."""


def _os_reason(exc: OSError) -> str:
    return exc.strerror or type(exc).__name__


def _make_dir(folder: Path, target: str) -> None:
    """``mkdir -p folder``; an existing file in the way, or no permission, raises :class:`OutputError`."""
    for parent in (folder, *folder.parents):
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{target}: cannot write here: {parent} is a file, expected a folder")
        if parent.exists():
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{target}: cannot create the folder {folder}: {_os_reason(exc)}") from None


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file + ``os.replace``); create parent folders.

    Raises
    ------
    OutputError
        When the folder cannot be created or written, or the write fails (disk full); no file is left behind.
    """
    path = Path(path)
    _make_dir(path.parent, str(path))
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file normal permissions
        os.replace(tmp, path)
    except OSError as exc:
        raise OutputError(f"{path}: cannot write: {_os_reason(exc)}") from None
    finally:  # after the rename the temp name is gone; after a failure it must not stay behind
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def _default(obj: Any) -> Any:
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    from twinspect.core.errors import DataFormatError

    raise DataFormatError(f"cannot serialise {type(obj).__name__} to JSON")


def write_json(path: str | os.PathLike[str], obj: Any, indent: int | None = 2) -> Path:
    """Serialise ``obj`` (numpy scalars/arrays allowed) to ``path`` atomically."""
    return atomic_write_text(path, json.dumps(obj, indent=indent, default=_default) + "\n")


def read_json(path: str | os.PathLike[str]) -> Any:
    """Read a JSON file through :func:`twinspect.io.jsonio.load_json` (size and depth limits); every problem
    raises :class:`DataFormatError` naming the file."""
    return load_json(path)


def prepare_output_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Create the output folder ``path`` if needed and check that files can be written into it.

    Parameters
    ----------
    path : path
        The folder.
    option : str
        How the user named it (for the message), e.g. ``"--out"``.

    Returns
    -------
    Path

    Raises
    ------
    OutputError
        When ``path`` is a file, lies under a file, or cannot be created or written (read-only, immutable,
        no permission). Checked by writing a temporary file, so it also holds for root and ``chattr +i``.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(f"{option} {path}: is a file; expected a folder (new or existing)")
    _make_dir(path, f"{option} {path}")
    try:
        fd, tmp = tempfile.mkstemp(prefix=".write-check.", suffix=".tmp", dir=path)
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        raise OutputError(f"{option} {path}: folder is not writable: {_os_reason(exc)}") from None
    return path


def remove_stale_temp_files(folder: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files (``.*.tmp``) a killed run left anywhere under ``folder``; return them."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed = []
    for tmp in sorted(folder.rglob(TEMP_GLOB)):
        if tmp.is_file() and not tmp.is_symlink():
            try:
                tmp.unlink()
            except OSError as exc:
                raise OutputError(f"{tmp}: cannot remove this stale temporary file: {_os_reason(exc)}") from None
            removed.append(tmp)
    return removed
