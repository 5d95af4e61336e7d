"""Shared CLI helpers: one-line errors, JSON output, progress bars."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from twinspect.core.errors import TwinspectError

err_console = Console(stderr=True)
console = Console()


def fail(message: str, code: int = 2) -> None:
    """Print ``error: message`` on one line to stderr and exit with ``code``."""
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def print_json(obj) -> None:
    from twinspect.io.atomic import _default

    sys.stdout.write(json.dumps(obj, indent=2, default=_default) + "\n")
    sys.stdout.flush()


@contextmanager
def progress_bar(quiet: bool = False):
    """A rich progress bar on stderr (silent with ``quiet``); yields ``update(label, done, total)``."""
    if quiet:
        yield lambda *a, **k: None
        return
    with Progress(
        TextColumn("[bold blue]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=err_console, transient=False,
    ) as prog:
        tasks: dict[str, int] = {}

        def update(label: str, done: int, total: int) -> None:
            if label not in tasks:
                tasks[label] = prog.add_task(label, total=total)
            prog.update(tasks[label], completed=done, total=total)

        yield update


def run_cli(app, argv: list[str]) -> int:
    try:
        rc = app(args=argv, standalone_mode=False, prog_name="twinspect")
    except typer.Exit as exc:
        return exc.exit_code
    except TwinspectError as exc:
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        return 2
    except Exception as exc:  # click usage errors (typer may ship its own copy of click)
        name = type(exc).__name__
        if name == "Abort":
            return 130
        if hasattr(exc, "show") and hasattr(exc, "exit_code"):
            exc.show()
            return 2 if name in ("UsageError", "BadParameter", "NoSuchOption", "MissingParameter") else exc.exit_code
        raise
    return rc if isinstance(rc, int) else 0
