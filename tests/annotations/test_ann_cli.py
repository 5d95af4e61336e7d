"""``twinspect annotations``: exit codes and outputs."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from twinspect.cli import main


@pytest.fixture
def invoke(capsys):
    """Run ``twinspect annotations ARGS`` through the real entry point; exit code, stdout and both streams."""

    def run(args: list[str]) -> SimpleNamespace:
        capsys.readouterr()
        rc = main(["annotations", *args])
        out = capsys.readouterr()
        return SimpleNamespace(exit_code=rc, stdout=out.out, output=out.out + out.err)

    return run


def test_validate_exit_codes(invoke, dataset, edit_json, tmp_path):
    ok = invoke(["validate", str(dataset.root)])
    assert ok.exit_code == 0, ok.output
    assert "OK" in ok.stdout
    edit_json(dataset.scene0, lambda d: d["annotations"][0].pop("bbox"))
    edit_json(dataset.scene1, lambda d: d["images"][0].update(height=10))
    bad = invoke(["validate", str(dataset.root)])
    assert bad.exit_code == 1
    lines = bad.stdout.splitlines()
    assert len(lines) == 2
    assert "000000" in lines[0] and "annotation 1: bbox:" in lines[0]
    assert "000001" in lines[1] and "images[0].height" in lines[1]
    missing = invoke(["validate", str(tmp_path / "nope")])
    assert missing.exit_code == 2
    assert "no such folder" in missing.output


def test_validate_json(invoke, dataset, edit_json):
    result = invoke(["validate", str(dataset.root), "--json"])
    assert result.exit_code == 0
    assert json.loads(result.stdout)["ok"] is True
    edit_json(dataset.scene0, lambda d: d["annotations"][1].update(score=2.0))
    result = invoke(["validate", str(dataset.root), "--json"])
    assert result.exit_code == 1
    report = json.loads(result.stdout)
    assert report["ok"] is False
    assert [(i["annotation_id"], i["field"]) for i in report["issues"]] == [(2, "score")]


def test_stats(invoke, dataset, tmp_path, edit_json):
    result = invoke(["stats", str(dataset.root), "--json"])
    assert result.exit_code == 0, result.output
    stats = json.loads(result.stdout)
    assert stats["annotations"] == 5 and stats["annotations_per_category"]["type"] == 2
    table = invoke(["stats", str(dataset.root)])
    assert table.exit_code == 0, table.output
    assert "crack" in table.stdout and "super-category" in table.stdout
    assert invoke(["stats", str(tmp_path / "nope")]).exit_code == 2
    edit_json(dataset.scene0, lambda d: d["annotations"][0].update(image_id=9))
    broken = invoke(["stats", str(dataset.root)])
    assert broken.exit_code == 1 and "image_id" in broken.output


def test_flatten(invoke, dataset, tmp_path):
    out = tmp_path / "flat" / "coco.json"
    result = invoke(["flatten", str(dataset.root), "--out", str(out)])
    assert result.exit_code == 0, result.output
    flat = json.loads(out.read_text())
    assert len(flat["images"]) == 3 and len(flat["annotations"]) == 5
    assert invoke(["flatten", str(tmp_path / "nope"), "--out", str(out)]).exit_code == 2


def test_schema(invoke, tmp_path):
    result = invoke(["schema"])
    assert result.exit_code == 0
    schema = json.loads(result.stdout)
    assert "DefectAnnotation" in schema["$defs"]
    out = tmp_path / "schema.json"
    assert invoke(["schema", "--out", str(out)]).exit_code == 0
    assert json.loads(out.read_text()) == schema
