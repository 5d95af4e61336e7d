"""``twinspect bench pose``: ICP refinement from perturbed poses, or the initial pose from scratch."""

from __future__ import annotations

from pathlib import Path

import typer

from twinspect.cli.common import console, print_json, progress_bar


def pose(
    trials: int = typer.Option(1000, min=1, help="Perturbed poses to refine (--initial perturb)."),
    max_rot_deg: float = typer.Option(10.0, "--max-rot-deg", min=0.0,
                                      help="Rotation error: angle uniform in [0, max] deg."),
    max_trans_mm: float = typer.Option(10.0, "--max-trans-mm", min=0.0,
                                       help="Translation error: length uniform in [0, max] mm."),
    scene: str = typer.Option("synthetic", help="synthetic (motor-like scenes), lmo (the LM-O can, real depth), or "
                                                "with --initial global a BOP scene folder of several objects "
                                                "(DATASET/test/NNNNNN): each object from scratch against its GT."),
    detector: str = typer.Option("auto", help="With --scene PATH: the detector of the first frame (auto, clutter, "
                                              "plane or onnx:PATH, as for inspect; oracle: each object's "
                                              "bbox_visib as a trained detector's box)."),
    min_visible: float = typer.Option(0.9, min=0.0, max=1.0, help="With --scene PATH: objects at least this "
                                                                  "visible (BOP visib_fract)."),
    initial: str = typer.Option("perturb",
                                help="perturb: refine perturbed GT poses; global: initial pose from scratch."),
    frames: int | None = typer.Option(None, min=1,
                                      help="Synthetic frames (default: 10 for perturb, 20 for global)."),
    seed: int = typer.Option(0, help="Seed of scenes and perturbations."),
    resolve_symmetry: bool = typer.Option(False, "--resolve-symmetry",
                                          help="After ICP, pick the symmetric twin whose colours match best."),
    peers: str = typer.Option("all", help="Peers run beside ours on the same frames and starts, comma-separated: "
                                          "perturb: open3d_icp, open3d_icp_visible; global: fpfh_ransac, ppf; "
                                          "'all' or 'none'."),
    json_out: bool = typer.Option(False, "--json", help="Print the report as JSON on stdout."),
    plot: Path | None = typer.Option(None, help="Write a PNG here: the ADD histogram, and success rates and "
                                                "times of ours and the peers."),
    quiet: bool = typer.Option(False, "--quiet", "-q"),
) -> None:
    """Pose benchmark: success rates at ADD thresholds, rotation/translation errors before/after, ms per ICP; the
    same for the peers (Open3D ICP; FPFH + RANSAC and OpenCV PPF with --initial global) and the ratios."""
    from twinspect.bench.pose import INITIAL_PEERS, REFINE_PEERS, bench_initial, bench_refine, plot_pose_bench
    from twinspect.core.errors import TwinspectError

    # TwinspectError: run_cli turns it into one line on stderr and exit code 2
    if scene not in ("synthetic", "lmo"):
        if not Path(scene).is_dir():
            raise TwinspectError(f"--scene must be synthetic, lmo or a BOP scene folder, got {scene!r} (no such "
                                 f"folder)")
        if initial != "global":
            raise TwinspectError("--scene PATH needs --initial global (the first frame from scratch, per object)")
        _scene_initial(Path(scene), detector, min_visible, json_out, quiet)
        return
    if initial not in ("perturb", "global"):
        raise TwinspectError(f"--initial must be perturb or global, got {initial!r}")
    if initial == "global" and scene != "synthetic":
        raise TwinspectError("--initial global runs on synthetic frames only")
    known = INITIAL_PEERS if initial == "global" else REFINE_PEERS
    chosen = _peer_names(peers, known, initial)
    with progress_bar(quiet or json_out) as update:
        if initial == "global":
            report = bench_initial(frames=frames or 20, seed=seed, progress=update, peers=chosen)
        else:
            report = bench_refine(scene, trials, max_rot_deg, max_trans_mm, frames or 10, seed,
                                  resolve_symmetry=resolve_symmetry, progress=update, peers=chosen)
    if plot is not None:
        plot_pose_bench(report, plot)
    if json_out:
        print_json(report)
        return
    if quiet:
        return
    _print_report(report)


def _scene_initial(scene: Path, detector: str, min_visible: float, json_out: bool, quiet: bool) -> None:
    """``bench pose --initial global --scene PATH``: every object of a real BOP scene from scratch."""
    from rich.table import Table

    from twinspect.bench.scene import bench_initial_scene

    with progress_bar(quiet or json_out) as update:
        report = bench_initial_scene(scene, detector, min_visible=min_visible, progress=update)
    if json_out:
        print_json(report)
        return
    if quiet:
        return
    s = report["summary"]
    t = Table(title=f"first frame from scratch ({detector}) on {scene}: {s['posed']} of {s['objects']} posed within "
                    f"10 % of the diameter, {s['same_verdicts']} with the ground-truth pose's verdicts, "
                    f"{s['seconds_median']:.2f} s median")
    for c in ("image", "object", "visible", "box IoU", "metric", "error mm", "limit mm", "verdicts", "same", "s"):
        t.add_column(c)
    for r in report["objects"]:
        t.add_row(str(r["im_id"]), str(r["obj_id"]), f"{r['visible']:.2f}", f"{r['iou']:.3f}", r["metric"],
                  "-" if r["error_mm"] is None else f"{r['error_mm']:.1f}", f"{r['limit_mm']:.1f}",
                  ",".join(r["verdicts"]), str(r["same_verdicts_as_gt_pose"]), f"{r['seconds']:.2f}")
    console.print(t)


def _peer_names(peers: str, known: tuple[str, ...], initial: str) -> tuple[str, ...]:
    """``--peers`` as a tuple of names (``all``: every peer of this mode, ``none``: none)."""
    from twinspect.core.errors import TwinspectError

    spec = peers.strip().lower()
    if spec == "all":
        return known
    if spec in ("none", ""):
        return ()
    names = tuple(n.strip() for n in spec.split(",") if n.strip())
    bad = [n for n in names if n not in known]
    if bad:
        raise TwinspectError(f"--peers: {', '.join(bad)} not a peer of --initial {initial}; expected 'all', 'none' "
                             f"or some of {', '.join(known)}")
    return names


def _print_peers(report: dict) -> None:
    """Ours and every peer side by side: success rates, median ADD and time, and the time ratio."""
    from rich.table import Table

    peers = report.get("peers") or {}
    if not peers:
        return
    refine = report["benchmark"] == "pose_refine"
    names = ["ours", *peers]
    t = Table(title="ours and the peers, same frames and starts")
    t.add_column("")
    for n in names:
        t.add_column(n)
    if refine:
        for th in report["thresholds_mm"]:
            t.add_row(f"ADD < {th:g} mm", f"{report['success_after'][th]:.1%}",
                      *(f"{p['success'][th]:.1%}" for p in peers.values()))
        t.add_row("median ADD mm", f"{report['add_mm']['after']['median']:.3g}",
                  *(f"{p['add_mm']['median']:.3g}" for p in peers.values()))
        tkey, unit = "refine_ms", "ms"
    else:
        t.add_row(f"ADD < {report['success_threshold_mm']:.1f} mm", f"{report['success']:.1%}",
                  *(f"{p['success']:.1%}" for p in peers.values()))
        t.add_row("same, up to symmetry", f"{report['success_symmetric']:.1%}",
                  *(f"{p['success_symmetric']:.1%}" for p in peers.values()))
        t.add_row("median ADD mm", f"{report['add_mm']['median']:.3g}",
                  *(f"{p['add_mm']['median']:.3g}" for p in peers.values()))
        tkey, unit = "seconds_per_frame", "s"
    t.add_row(f"{unit} (median)", f"{report[tkey]['median']:.3g}",
              *(f"{p[tkey]['median']:.3g}" for p in peers.values()))
    ratios = [report["ratios"][n][f"{tkey}_peer_over_ours"] for n in peers]
    t.add_row("time peer / ours", "1", *("-" if r is None else f"{r:.3g}" for r in ratios))
    t.add_row("set-up ms (once)", "-", *(f"{p['setup_ms']:.0f}" for p in peers.values()))
    console.print(t)


def _print_report(report: dict) -> None:
    from rich.table import Table

    if report["benchmark"] == "pose_initial":
        console.print(
            f"initial pose from scratch, {report['frames']} frames: success {report['success']:.1%} "
            f"(ADD < {report['success_threshold_mm']:.1f} mm), symmetric {report['success_symmetric']:.1%}, "
            f"failed {report['failed_fraction']:.1%}, median ADD {report['add_mm']['median']:.2f} mm, "
            f"{report['seconds_per_frame']['median']:.2f} s/frame (median)"
        )
        _print_peers(report)
        return
    t = Table(title=f"pose refinement: {report['scene']} ({report['model']}), {report['trials']} trials, "
                    f"0-{report['max_rot_deg']:g} deg / 0-{report['max_trans_mm']:g} mm")
    t.add_column("ADD <")
    t.add_column("before")
    t.add_column("after")
    sym = report["symmetry_order"] > 1
    if sym:
        t.add_column(f"after, up to {report['symmetry_order']}-fold symmetry")
    for th in report["thresholds_mm"]:
        row = [f"{th:g} mm", f"{report['success_before'][th]:.1%}", f"{report['success_after'][th]:.1%}"]
        t.add_row(*row, *([f"{report['success_after_symmetric'][th]:.1%}"] if sym else []))
    console.print(t)
    e = Table(title="errors (mean / median)")
    for c in ("metric", "before", "after"):
        e.add_column(c)
    for key, label in (("add_mm", "ADD mm"), ("rotation_error_deg", "rotation deg"),
                       ("rotation_error_frobenius", "rotation ||dR||_F"), ("translation_error_mm", "translation mm")):
        b, a = report[key]["before"], report[key]["after"]
        e.add_row(label, f"{b['mean']:.4g} / {b['median']:.4g}", f"{a['mean']:.4g} / {a['median']:.4g}")
    console.print(e)
    ms = report["refine_ms"]
    console.print(f"refinement: median {ms['median']:.1f} ms, p90 {ms['p90']:.1f} ms; "
                  f"failed {report['failed_fraction']:.1%} {report['failure_reasons'] or ''}")
    _print_peers(report)
