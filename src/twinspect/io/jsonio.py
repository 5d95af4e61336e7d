"""Reading JSON input: the one loader every JSON file twinspect reads goes through.

:func:`load_json` bounds what a file may hold (size, nesting depth, integer width) and turns every way a file
can be wrong (missing, a folder, unreadable, empty, not UTF-8, not JSON, too large, too deep) into one
:class:`~twinspect.core.errors.TwinspectError` subclass whose message names the file and, where the file got
that far, the line or the field. Nothing else ever comes out of it: no ``RecursionError``, ``MemoryError``
or ``UnicodeDecodeError``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from twinspect.core.errors import DataFormatError, TwinspectError

__all__ = ["load_json", "parse_json", "json_path", "MAX_JSON_BYTES", "MAX_JSON_DEPTH", "MAX_JSON_INT_DIGITS"]

MAX_JSON_BYTES = 512 * 2**20
"""Largest JSON file read (bytes); a larger one is refused before it is read."""
MAX_JSON_DEPTH = 64
"""Deepest nesting of arrays and objects accepted (every twinspect format needs fewer than 10 levels)."""
MAX_JSON_INT_DIGITS = 20
"""Longest integer literal accepted (digits): 64-bit integers need at most 20."""


class _IntTooLong(TwinspectError):
    """Raised from inside ``json.loads`` by the integer hook; turned into an error naming the file."""

    def __init__(self, literal: str) -> None:
        super().__init__(literal)
        self.literal = literal


def _parse_int(literal: str) -> int:
    if len(literal.lstrip("-")) > MAX_JSON_INT_DIGITS:
        raise _IntTooLong(literal)
    return int(literal)


def json_path(keys: list[Any] | tuple[Any, ...]) -> str:
    """``["images", 0, "height"]`` as ``images[0].height`` (the way fields are named in error messages)."""
    out = ""
    for k in keys:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else str(k))
    return out or "(top level)"


def _too_deep(data: Any, max_depth: int) -> list[Any] | None:
    """The keys down to the first value nested deeper than ``max_depth``, or ``None`` (no recursion)."""
    stack: list[tuple[Any, list[Any]]] = [(data, [])]
    while stack:
        value, keys = stack.pop()
        if len(keys) >= max_depth:
            return keys
        if isinstance(value, dict):
            stack.extend((v, [*keys, k]) for k, v in value.items() if isinstance(v, dict | list))
        elif isinstance(value, list):
            stack.extend((v, [*keys, i]) for i, v in enumerate(value) if isinstance(v, dict | list))
    return None


def _line_col(text: str, index: int) -> str:
    line = text.count("\n", 0, index) + 1
    return f"line {line} column {index - (text.rfind(chr(10), 0, index) + 1) + 1}"


def parse_json(text: str, where: str, *, max_depth: int = MAX_JSON_DEPTH,
               error: type[TwinspectError] = DataFormatError) -> Any:
    """Parse JSON text under the limits of :func:`load_json`; ``where`` (a file name) leads every message.

    Parameters
    ----------
    text : str
        The JSON document.
    where : str
        What the text is (a path), named in errors.
    max_depth : int
        Deepest nesting of arrays and objects accepted.
    error : type of TwinspectError
        Raised on every problem.

    Returns
    -------
    Any
        The parsed value (``NaN`` and ``Infinity`` literals become floats, as Python's ``json`` reads them).
    """
    if not text.strip():
        raise error(f"{where}: file is empty; expected a JSON document")
    try:
        data = json.loads(text, parse_int=_parse_int)
    except _IntTooLong as exc:
        digits = len(exc.literal.lstrip("-"))
        at = text.find(exc.literal)
        raise error(f"{where}: {_line_col(text, max(at, 0))}: integer of {digits} digits "
                    f"({exc.literal[:12]}...); expected at most {MAX_JSON_INT_DIGITS} digits (64 bits)") from None
    except json.JSONDecodeError as exc:
        raise error(f"{where}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
    except RecursionError:
        raise error(f"{where}: JSON nested too deep; expected at most {max_depth} levels of arrays and objects"
                    ) from None
    except (ValueError, MemoryError) as exc:  # e.g. a number literal Python cannot convert
        raise error(f"{where}: not valid JSON: {type(exc).__name__}: {str(exc)[:200]}") from None
    deep = _too_deep(data, max_depth)
    if deep is not None:
        raise error(f"{where}: {json_path(deep[:6])}{'...' if len(deep) > 6 else ''}: JSON nested too deep; "
                    f"expected at most {max_depth} levels of arrays and objects, got more")
    return data


def load_json(path: str | os.PathLike[str], *, max_bytes: int = MAX_JSON_BYTES, max_depth: int = MAX_JSON_DEPTH,
              error: type[TwinspectError] = DataFormatError, what: str = "JSON file") -> Any:
    """Read a JSON file; every problem raises ``error`` (a :class:`TwinspectError` subclass) naming the file.

    Parameters
    ----------
    path : path
        The file.
    max_bytes : int
        Largest file accepted (checked before reading).
    max_depth : int
        Deepest nesting of arrays and objects accepted.
    error : type of TwinspectError
        The error raised (e.g. :class:`ModelError` for assembly files); :class:`DataFormatError` by default.
    what : str
        What the file is, for the "not found" message (``"camera file"``, ``"result file"``).

    Returns
    -------
    Any
        The parsed JSON. A UTF-8 byte order mark is accepted.
    """
    path = Path(path)
    try:
        if not path.exists():
            raise error(f"{path}: {what} not found")
        if path.is_dir():
            raise error(f"{path}: is a folder; expected a {what}")
        size = path.stat().st_size
        if size > max_bytes:
            raise error(f"{path}: {size} bytes; expected a {what} of at most {max_bytes} bytes")
        raw = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start}: {raw[exc.start:exc.start + 1]!r}); "
                    f"expected a {what} in UTF-8") from None
    return parse_json(text, str(path), max_depth=max_depth, error=error)
