"""The ``twinspect`` command line (typer + rich). Nothing in the library imports this package."""

import sys

import typer

from twinspect.cli.common import fail, run_cli

__all__ = ["app", "main"]

app = typer.Typer(
    name="twinspect",
    help="Zero-shot visual quality inspection against a real-time RGB-D digital twin.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _register() -> None:
    from twinspect.cli import bench, calibrate_cmd, demo, evaluate_cmd, inspect_cmd, serve_cmd, synth_cmd, train_cmd

    app.add_typer(bench.app, name="bench", help="Benchmarks (JSON on stdout with --json).")
    app.command("demo")(demo.demo)
    app.command("synth")(synth_cmd.synth)
    app.command("example")(synth_cmd.example)
    app.command("inspect")(inspect_cmd.inspect)
    app.command("evaluate")(evaluate_cmd.evaluate)
    app.command("calibrate")(calibrate_cmd.calibrate)
    app.command("train-detector")(train_cmd.train_detector)
    app.command("serve")(serve_cmd.serve)
    import importlib

    annotations_cli = importlib.import_module("twinspect.cli.annotations")
    app.add_typer(annotations_cli.app, name="annotations", help="Validate, summarise and convert defect annotations.")


_register()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``twinspect`` script; bad input ends with one line on stderr and exit code 2."""
    return run_cli(app, sys.argv[1:] if argv is None else argv)


__all__ += ["fail"]
