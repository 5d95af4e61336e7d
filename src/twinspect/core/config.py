"""Validators shared by every config dataclass's ``__post_init__``: one place, one message style.

Each raises :class:`~twinspect.core.errors.ConfigError` naming the config, the field, what was expected and the
value that came, e.g. ``ICPConfig.min_fitness must be a fraction in [0, 1], got 1.5``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from twinspect.core.errors import ConfigError

__all__ = ["check_fractions", "check_non_negative", "check_positive", "check_ints", "check_choice", "field_values"]


def field_values(config: Any, names: Iterable[str]) -> list[tuple[str, Any]]:
    """``(name, value)`` of the named attributes of ``config``."""
    return [(n, getattr(config, n)) for n in names]


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _fail(config: Any, name: str, expected: str, value: Any) -> ConfigError:
    return ConfigError(f"{type(config).__name__}.{name} must be {expected}, got {value!r}")


def check_fractions(config: Any, *names: str) -> None:
    """Each named field is a number in [0, 1]."""
    for n, v in field_values(config, names):
        if not _is_number(v) or not 0.0 <= v <= 1.0:
            raise _fail(config, n, "a fraction in [0, 1]", v)


def check_non_negative(config: Any, *names: str, allow_none: bool = False, allow_inf: bool = False) -> None:
    """Each named field is a finite number >= 0 (``None`` allowed with ``allow_none``)."""
    for n, v in field_values(config, names):
        if v is None and allow_none:
            continue
        if not _is_number(v) or math.isnan(v) or v < 0 or (math.isinf(v) and not allow_inf):
            raise _fail(config, n, "a number >= 0" + (" or None" if allow_none else ""), v)


def check_positive(config: Any, *names: str, allow_none: bool = False) -> None:
    """Each named field is a finite number > 0 (``None`` allowed with ``allow_none``)."""
    for n, v in field_values(config, names):
        if v is None and allow_none:
            continue
        if not _is_number(v) or not math.isfinite(v) or v <= 0:
            raise _fail(config, n, "a number > 0" + (" (or None: automatic)" if allow_none else ""), v)


def check_ints(config: Any, *names: str, minimum: int = 0, allow_none: bool = False) -> None:
    """Each named field is an integer >= ``minimum``."""
    for n, v in field_values(config, names):
        if v is None and allow_none:
            continue
        if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
            raise _fail(config, n, f"an integer >= {minimum}" + (" or None" if allow_none else ""), v)


def check_choice(config: Any, name: str, choices: Iterable[Any]) -> None:
    """The named field is one of ``choices``."""
    v = getattr(config, name)
    options = tuple(choices)
    if v not in options:
        raise _fail(config, name, "one of " + ", ".join(repr(c) for c in options), v)
