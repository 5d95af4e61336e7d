"""``bench inspect``: per-stage timings of first and carried frames, and the peak resident memory."""

import json

import pytest
import typer

from twinspect.bench.inspect import _with_other, bench_inspect, plot_inspect_bench
from twinspect.cli.common import run_cli
from twinspect.core.errors import ConfigError, DataFormatError


def _check_report(rep: dict, frames: int, scenes: int) -> None:
    assert rep["benchmark"] == "inspect" and rep["frames"] == frames and rep["scenes"] == scenes
    groups = rep["groups"]
    assert groups["first"]["frames"] + groups["carried"]["frames"] == groups["all"]["frames"] == frames
    assert groups["first"]["frames"] >= scenes  # every scene's first view is estimated from scratch
    for g in ("first", "carried"):
        stages = groups[g]["stages_ms"]
        if not groups[g]["frames"]:
            continue
        assert stages["total"]["n"] == groups[g]["frames"] and stages["total"]["median"] > 0
        assert {"render", "compare_and_judge", "other"} <= set(stages)
        for s in stages.values():
            assert s["median"] >= 0 and s["p95"] >= s["median"] - 1e-9 and s["n"] >= 1
        assert all(0 <= v <= 1.0 for v in groups[g]["share_of_total_median"].values())
    assert {"initial_pose", "detect"} <= set(groups["first"]["stages_ms"])
    assert rep["peak_rss_mb"] >= rep["rss_start_mb"] > 0 and rep["wall_s"] > 0


def test_bench_inspect_on_a_generated_set(tmp_path):
    rep = bench_inspect(scenes=1, waypoints=2, seed=5)
    _check_report(rep, frames=2, scenes=1)
    assert rep["dataset"].startswith("synthetic") and rep["warmup_ms"] > 0
    if rep["groups"]["carried"]["frames"]:
        assert rep["ratios"]["first_over_carried_total"] > 1
    json.loads(json.dumps(rep))
    assert plot_inspect_bench(rep, tmp_path / "stages.png").stat().st_size > 1000


def test_bench_inspect_cli_on_a_dataset(small_inspected, capsys, tmp_path):
    from twinspect.cli.bench import inspect

    ds, _ = small_inspected
    app = typer.Typer()
    app.command("inspect")(inspect)
    app.command("other")(lambda: None)
    png = tmp_path / "p.png"
    assert run_cli(app, ["inspect", "--dataset", str(ds), "--scenes", "1", "--no-warmup", "--json",
                         "--plot", str(png)]) == 0
    rep = json.loads(capsys.readouterr().out)
    _check_report(rep, frames=2, scenes=1)
    assert rep["dataset"] == str(ds) and rep["warmup_ms"] is None and png.stat().st_size > 1000
    assert run_cli(app, ["inspect", "--dataset", str(tmp_path)]) == 2
    assert "camera.json" in capsys.readouterr().err


def test_bench_inspect_bad_input(tmp_path):
    with pytest.raises(ConfigError):
        bench_inspect(scenes=0)
    with pytest.raises(DataFormatError, match="camera.json"):
        bench_inspect(tmp_path)


def test_other_is_the_rest_of_the_total():
    assert _with_other({"refine": 20.0, "render": 5.0, "total": 40.0})["other"] == pytest.approx(15.0)
    assert _with_other({"refine": 20.0, "total": 19.0})["other"] == 0.0
    assert "other" not in _with_other({"refine": 1.0})
