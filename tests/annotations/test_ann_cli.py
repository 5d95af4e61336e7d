"""``twinspect annotations``: exit codes and outputs."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from twinspect.cli.annotations import app

runner = CliRunner()


def test_validate_exit_codes(dataset, edit_json, tmp_path):
    ok = runner.invoke(app, ["validate", str(dataset.root)])
    assert ok.exit_code == 0, ok.output
    assert "OK" in ok.stdout
    edit_json(dataset.scene0, lambda d: d["annotations"][0].pop("bbox"))
    edit_json(dataset.scene1, lambda d: d["images"][0].update(height=10))
    bad = runner.invoke(app, ["validate", str(dataset.root)])
    assert bad.exit_code == 1
    lines = bad.stdout.splitlines()
    assert len(lines) == 2
    assert "000000" in lines[0] and "annotation 1: bbox:" in lines[0]
    assert "000001" in lines[1] and "images[0].height" in lines[1]
    missing = runner.invoke(app, ["validate", str(tmp_path / "nope")])
    assert missing.exit_code == 2
    assert "no such folder" in missing.output


def test_validate_json(dataset, edit_json):
    result = runner.invoke(app, ["validate", str(dataset.root), "--json"])
    assert result.exit_code == 0
    assert json.loads(result.stdout)["ok"] is True
    edit_json(dataset.scene0, lambda d: d["annotations"][1].update(score=2.0))
    result = runner.invoke(app, ["validate", str(dataset.root), "--json"])
    assert result.exit_code == 1
    report = json.loads(result.stdout)
    assert report["ok"] is False
    assert [(i["annotation_id"], i["field"]) for i in report["issues"]] == [(2, "score")]


def test_stats(dataset, tmp_path, edit_json):
    result = runner.invoke(app, ["stats", str(dataset.root), "--json"])
    assert result.exit_code == 0, result.output
    stats = json.loads(result.stdout)
    assert stats["annotations"] == 5 and stats["annotations_per_category"]["type"] == 2
    table = runner.invoke(app, ["stats", str(dataset.root)])
    assert table.exit_code == 0, table.output
    assert "crack" in table.stdout and "super-category" in table.stdout
    assert runner.invoke(app, ["stats", str(tmp_path / "nope")]).exit_code == 2
    edit_json(dataset.scene0, lambda d: d["annotations"][0].update(image_id=9))
    broken = runner.invoke(app, ["stats", str(dataset.root)])
    assert broken.exit_code == 1 and "image_id" in broken.output


def test_flatten(dataset, tmp_path):
    out = tmp_path / "flat" / "coco.json"
    result = runner.invoke(app, ["flatten", str(dataset.root), "--out", str(out)])
    assert result.exit_code == 0, result.output
    flat = json.loads(out.read_text())
    assert len(flat["images"]) == 3 and len(flat["annotations"]) == 5
    assert runner.invoke(app, ["flatten", str(tmp_path / "nope"), "--out", str(out)]).exit_code == 2


def test_schema(tmp_path):
    result = runner.invoke(app, ["schema"])
    assert result.exit_code == 0
    schema = json.loads(result.stdout)
    assert "DefectAnnotation" in schema["$defs"]
    out = tmp_path / "schema.json"
    assert runner.invoke(app, ["schema", "--out", str(out)]).exit_code == 0
    assert json.loads(out.read_text()) == schema
