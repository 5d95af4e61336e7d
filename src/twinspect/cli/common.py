"""Shared CLI helpers: one-line errors, JSON output, progress bars."""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from typing import NoReturn

import click
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

from twinspect.core.errors import TwinspectError, UsageError

err_console = Console(stderr=True)
console = Console()


class CommandError(UsageError, click.ClickException):
    """A command stopped on bad usage or input: one line on stderr, exit ``exit_code`` (also when the typer app is
    run on its own, where click prints it)."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        UsageError.__init__(self, message, exit_code)
        click.ClickException.__init__(self, message)
        self.exit_code = int(exit_code)


def fail(message: str, code: int = 2) -> NoReturn:
    """Stop the command: :func:`run_cli` prints ``error: message`` on one line to stderr and exits with ``code``."""
    raise CommandError(message, exit_code=code)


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
        tasks: dict[str, TaskID] = {}

        def update(label: str, done: int, total: int) -> None:
            if label not in tasks:
                tasks[label] = prog.add_task(label, total=total)
            prog.update(tasks[label], completed=done, total=total)

        yield update


def printable(text: str) -> str:
    """``text`` with what cannot be printed as UTF-8 (the undecodable bytes of a path) as backslash escapes."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


def _error_line(message: str) -> None:
    err_console.print(f"[bold red]error:[/] {escape(printable(message))}", highlight=False, soft_wrap=True)


def run_cli(app: typer.Typer, argv: list[str]) -> int:
    """Run the typer ``app``; a :class:`TwinspectError` becomes one line on stderr and exit code 2 (or its own,
    130 for a run stopped by SIGINT / SIGTERM); Ctrl-C elsewhere prints one line and exits with 130."""
    try:
        rc = app(args=argv, standalone_mode=False, prog_name="twinspect")
    except typer.Exit as exc:
        return exc.exit_code
    except TwinspectError as exc:
        _error_line(str(exc))
        return int(getattr(exc, "exit_code", 2))
    except (click.exceptions.Abort, KeyboardInterrupt):
        _error_line("interrupted; every output written so far is complete (atomic writes)")
        return 130
    except click.exceptions.ClickException as exc:  # usage errors: wrong or missing options
        exc.show()
        return 2 if isinstance(exc, click.exceptions.UsageError) else exc.exit_code
    return rc if isinstance(rc, int) else 0
