"""``twinspect annotations ...``: validate, summarise, flatten defect annotations, print their schema."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from twinspect.cli.common import console, fail

__all__ = ["app"]

app = typer.Typer(
    no_args_is_help=True, add_completion=False, help="Validate, summarise and convert defect annotations."
)

_DIR_HELP = "Dataset folder (with scenes/*/defects.json)."


def _echo_json(obj: Any) -> None:
    typer.echo(json.dumps(obj, indent=2))


def _require_dataset(directory: Path) -> None:
    if not directory.is_dir():
        fail(f"{directory}: expected a dataset folder, got no such folder", code=2)


def _read_valid(directory: Path, read: Callable[[Path], Any]) -> Any:
    """``read(directory)`` of a dataset whose annotations validate; exit 1 pointing at ``validate`` otherwise."""
    from twinspect.core.errors import AnnotationError

    _require_dataset(directory)
    try:
        return read(directory)
    except AnnotationError as exc:
        fail(f"{exc}\n(run 'twinspect annotations validate {directory}' for every error)", code=1)


@app.command("validate")
def validate(
    directory: Path = typer.Argument(..., metavar="DIR", help=_DIR_HELP),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
) -> None:
    """Check every defects.json of a dataset; exit 0 when valid, 1 listing the errors, 2 without DIR."""
    from twinspect.annotations import validate_dataset

    _require_dataset(directory)
    report = validate_dataset(directory)
    if json_out:
        _echo_json(report.to_dict())
    elif report.ok:
        typer.echo(f"OK: {directory}: {report.files_checked} file(s) checked, no errors")
    else:
        for line in report.lines():
            typer.echo(line)
    if not report.ok:
        fail(f"{len(report.issues)} error(s) in {directory}", code=1)


def _stats_tables(stats: dict[str, Any]) -> list[Table]:
    summary = Table(title="Dataset", show_header=False)
    summary.add_column("what")
    summary.add_column("count", justify="right")
    for key in (
        "format_version",
        "scenes",
        "images",
        "annotations",
        "predictions",
        "images_with_multiple_logical",
        "scenes_with_multiple_logical",
        "defect_free_images",
        "defect_free_scenes",
    ):
        summary.add_row(key.replace("_", " "), escape(str(stats[key])))
    categories = Table(title="Annotations per category")
    categories.add_column("category")
    categories.add_column("annotations", justify="right")
    categories.add_column("mean area (px)", justify="right")
    means = stats["mean_area_px_per_category"]
    for name, count in stats["annotations_per_category"].items():
        mean = f"{means[name]:.1f}" if name in means else "-"
        categories.add_row(escape(name), str(count), mean)
    roots = Table(title="Annotations per super-category")
    roots.add_column("super-category")
    roots.add_column("annotations", justify="right")
    for name, count in stats["annotations_per_supercategory"].items():
        roots.add_row(escape(name), str(count))
    scenes = Table(title="Annotations per scene")
    scenes.add_column("scene")
    scenes.add_column("annotations", justify="right")
    for name, count in stats["annotations_per_scene"].items():
        scenes.add_row(escape(name), str(count))
    return [summary, roots, categories, scenes]


@app.command("stats")
def stats(
    directory: Path = typer.Argument(..., metavar="DIR", help=_DIR_HELP),
    json_out: bool = typer.Option(False, "--json", help="Print the counts as JSON on stdout."),
) -> None:
    """Count images and defects per category, super-category and scene."""
    from twinspect.annotations import dataset_stats

    result = _read_valid(directory, dataset_stats)
    if json_out:
        _echo_json(result)
        return
    for table in _stats_tables(result):
        console.print(table)


@app.command("flatten")
def flatten(
    directory: Path = typer.Argument(..., metavar="DIR", help=_DIR_HELP),
    out: Path = typer.Option(..., "--out", help="Flat COCO JSON file to write."),
) -> None:
    """Write one COCO file for the whole dataset (ids renumbered, file names relative to DIR)."""
    from twinspect.annotations import to_flat_coco, write_json_atomic

    coco = _read_valid(directory, to_flat_coco)
    write_json_atomic(out, coco, coco_layout=True)
    typer.echo(f"wrote {out}: {len(coco['images'])} images, {len(coco['annotations'])} annotations")


@app.command("schema")
def schema(
    out: Path | None = typer.Option(None, "--out", help="Write the JSON Schema here instead of stdout."),
) -> None:
    """Print (or write) the JSON Schema of defects.json."""
    from twinspect.annotations import json_schema, write_json_atomic

    document = json_schema()
    if out is None:
        _echo_json(document)
    else:
        write_json_atomic(out, document)
        typer.echo(f"wrote {out}")
