"""The peers of the pose benchmarks (Open3D ICP, FPFH + RANSAC, OpenCV PPF) and their place in the reports."""

import json

import numpy as np
import pytest
import typer

from twinspect.bench.peers import (
    FPFHConfig,
    PeerICPConfig,
    PeerScale,
    PPFConfig,
    PPFMatcher,
    fpfh_model,
    fpfh_ransac_pose,
    model_cloud,
    object_points_above_table,
    open3d_icp,
)
from twinspect.bench.pose import bench_initial, bench_refine, perturb_pose, plot_pose_bench
from twinspect.cli.common import run_cli
from twinspect.core.errors import ConfigError, RegistrationError
from twinspect.evaluate import add
from twinspect.pose.settings import ICPConfig
from twinspect.synth.scenes import MotorSceneSimulator

# light settings: the defaults train PPF for ~30 s and run 200k RANSAC iterations
FAST_FPFH = FPFHConfig(ransac_iterations=20000)
FAST_PPF = PPFConfig(model_points=500, relative_sampling_step=0.1)


@pytest.fixture(scope="module")
def motor_scene():
    with MotorSceneSimulator() as sim:
        return sim.model, sim.scene(1000, depth_noise_mm=0.2, distractors=2)


def test_peer_icp_takes_our_scales():
    cfg = PeerICPConfig.like(ICPConfig(), visible_only=True)
    assert [(s.voxel_mm, s.max_corr_mm) for s in cfg.scales] == [(s.voxel_mm, s.max_corr_mm)
                                                                 for s in ICPConfig().scales]
    assert cfg.visible_only and cfg.box_margin_px == ICPConfig().box_margin_px
    with pytest.raises(ConfigError, match="max_iterations"):
        PeerICPConfig(scales=(PeerScale(1.0, 2.0, 0),))
    with pytest.raises(ConfigError, match="at least one"):
        PeerICPConfig(scales=())


def test_open3d_icp_moves_a_perturbed_start_onto_the_object(motor_scene):
    model, sc = motor_scene
    pts = model.sample_points(2000, seed=0)
    cloud = model_cloud(model, 8000)
    start = perturb_pose(sc.pose_gt, 5.0, 5.0, np.random.default_rng(0))
    res = open3d_icp(sc.frame, cloud, start, sc.box, PeerICPConfig.like(ICPConfig(), visible_only=True))
    assert res.pose is not None and res.time_ms > 0 and 0 < res.fitness <= 1
    assert add(res.pose, sc.pose_gt, pts) < min(1.0, add(start, sc.pose_gt, pts))
    with pytest.raises(RegistrationError):
        open3d_icp(sc.frame, cloud, start, (10, 10, 5, 5))


def test_table_removal_keeps_the_object_only(motor_scene):
    model, sc = motor_scene
    pts = object_points_above_table(sc.frame, sc.box)
    # in the model's frame every kept point lies on or above the table (z >= 0) and within the motor's height
    local = (pts - sc.pose_gt.t_mm) @ sc.pose_gt.R
    on_motor = (local[:, 2] > 0) & (local[:, 2] < model.bounds_mm[1, 2] + 3)
    assert len(pts) > 1000 and on_motor.mean() > 0.9


def test_fpfh_and_ppf_peers_return_timed_poses(motor_scene):
    model, sc = motor_scene
    r = fpfh_ransac_pose(sc.frame, fpfh_model(model_cloud(model, 10000), FAST_FPFH), sc.box, FAST_FPFH)
    assert r.pose is not None and r.time_ms > 0
    m = PPFMatcher(model, FAST_PPF)
    assert m.setup_ms > 0
    r = m.estimate(sc.frame, sc.box)
    assert r.pose is not None and r.time_ms > 0 and np.isfinite(r.rmse_mm)
    with pytest.raises(ConfigError):
        PPFConfig(relative_sampling_step=0.0)


def test_refine_report_has_the_peers_and_ratios(tmp_path):
    rep = bench_refine(trials=2, frames=1, seed=3)
    assert set(rep["peers"]) == {"open3d_icp", "open3d_icp_visible"} == set(rep["ratios"])
    for name, p in rep["peers"].items():
        assert all(0.0 <= v <= 1.0 for v in p["success"].values())
        assert {1.0, 0.25} <= set(p["success"]) and p["refine_ms"]["median"] > 0
        assert rep["ratios"][name]["refine_ms_peer_over_ours"] > 0
        assert set(rep["ratios"][name]["success_ours_minus_peer"]) == set(rep["success_after"])
        assert len(rep["samples"]["peer_add_after_mm"][name]) == 2
    json.loads(json.dumps(rep))
    assert plot_pose_bench(rep, tmp_path / "refine.png").stat().st_size > 1000
    with pytest.raises(ConfigError, match="unknown refinement peers"):
        bench_refine(trials=1, frames=1, peers=("meshlab",))


def test_initial_report_has_the_peers_and_ratios(tmp_path):
    rep = bench_initial(frames=1, seed=0, fpfh=FAST_FPFH, ppf=FAST_PPF)
    assert set(rep["peers"]) == {"fpfh_ransac", "ppf"} == set(rep["ratios"])
    for name, p in rep["peers"].items():
        assert 0.0 <= p["success"] <= 1.0 and 0.0 <= p["success_symmetric"] <= 1.0
        assert p["seconds_per_frame"]["median"] > 0 and p["setup_ms"] > 0
        r = rep["ratios"][name]
        assert r["seconds_per_frame_peer_over_ours"] > 0
        assert r["success_ours_minus_peer"] == pytest.approx(rep["success"] - p["success"])
    json.loads(json.dumps(rep))
    assert plot_pose_bench(rep, tmp_path / "initial.png").stat().st_size > 1000


def test_cli_peers_option(capsys):
    from twinspect.cli.pose_cmd import pose

    app = typer.Typer()
    app.command("pose")(pose)
    app.command("other")(lambda: None)
    assert run_cli(app, ["pose", "--trials", "1", "--frames", "1", "--peers", "open3d_icp_visible", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["peers"]) == ["open3d_icp_visible"] and "open3d_icp_visible" in out["ratios"]
    assert run_cli(app, ["pose", "--trials", "1", "--frames", "1", "--peers", "none", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["peers"] == {}
    assert run_cli(app, ["pose", "--trials", "1", "--peers", "ppf"]) == 2  # a peer of --initial global only
    assert "not a peer" in capsys.readouterr().err
