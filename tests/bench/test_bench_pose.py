import json

import numpy as np
import typer

from twinspect.bench.pose import bench_initial, bench_refine, perturb_pose, plot_pose_bench
from twinspect.cli.common import run_cli
from twinspect.core import Pose
from twinspect.evaluate import rotation_error_deg, translation_error_mm


def test_perturbation_stays_in_bounds(rng):
    gt = Pose.from_rotvec([0.1, 0.2, 0.3], [10, 20, 500])
    for _ in range(50):
        p = perturb_pose(gt, 10.0, 5.0, rng)
        assert rotation_error_deg(p.R, gt.R) <= 10.0 + 1e-9
        assert translation_error_mm(p.t_mm, gt.t_mm) <= 5.0 + 1e-9


def test_refine_benchmark_report_and_plot(tmp_path):
    rep = bench_refine(trials=4, frames=2, seed=3)
    assert rep["trials"] == 4 and rep["frames"] == 2
    assert rep["success_after"][1.0] == 1.0 and rep["failed_fraction"] == 0.0
    assert rep["add_mm"]["after"]["mean"] < rep["add_mm"]["before"]["mean"]
    assert len(rep["samples"]["add_after_mm"]) == 4
    json.dumps(rep)
    png = plot_pose_bench(rep, tmp_path / "hist.png")
    assert png.stat().st_size > 1000


def test_initial_benchmark_runs():
    rep = bench_initial(frames=1, seed=0, peers=())
    assert rep["frames"] == 1 and rep["success"] == 1.0
    assert np.isfinite(rep["seconds_per_frame"]["median"])


def test_cli_json(capsys):
    from twinspect.cli.pose_cmd import pose

    app = typer.Typer()
    app.command("pose")(pose)
    app.command("other")(lambda: None)
    assert run_cli(app, ["pose", "--trials", "2", "--frames", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["benchmark"] == "pose_refine" and out["trials"] == 2
    assert run_cli(app, ["pose", "--scene", "mars"]) != 0
