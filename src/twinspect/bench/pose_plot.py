"""Figures of the pose benchmarks (:mod:`twinspect.bench.pose`): ADD histograms before / after and, with peers,
their success rates and times beside ours (matplotlib, Agg; imported when a figure is drawn)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_pose_bench"]


def plot_pose_bench(report: dict, path: str | Path) -> Path:
    """PNG of a pose benchmark: the ADD histogram (log-spaced bins, thresholds marked) and, when the report has
    peers, the success rates and median times of ours and each peer side by side (written atomically)."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twinspect.io.atomic import atomic_write_bytes

    peers = report.get("peers") or {}
    fig, axes = plt.subplots(1, 3 if peers else 1, figsize=(17, 4.2) if peers else (7, 4), dpi=110, squeeze=False)
    _plot_histogram(axes[0][0], report)
    if peers:
        _plot_peer_bars(axes[0][1], axes[0][2], report)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())


_PEER_COLOURS = ("tab:blue", "tab:orange", "tab:purple", "tab:brown")


def _colours(report: dict) -> dict[str, str]:
    """One colour per method, the same in every panel: ours green, the peers after it."""
    return {"ours": "tab:green", **{k: _PEER_COLOURS[j % len(_PEER_COLOURS)]
                                    for j, k in enumerate(report.get("peers") or {})}}


def _plot_histogram(ax, report: dict) -> None:
    s = report["samples"]
    colours = _colours(report)
    # matplotlib's stub types ``bins`` as int | Sequence[float] | str; it takes any 1-D array
    bins: np.ndarray | int
    if "add_before_mm" in s:
        before, after = np.asarray(s["add_before_mm"]), np.asarray(s["add_after_mm"])
        peer_after = {k: np.asarray(v, np.float64) for k, v in s.get("peer_add_after_mm", {}).items()}
        finite = np.concatenate([before, after, *peer_after.values()])
        finite = finite[np.isfinite(finite)]
        lo = max(finite.min(), 1e-3)
        bins = np.logspace(np.log10(lo), np.log10(max(finite.max(), 10 * lo)), 50)
        ax.hist(before, bins=bins, alpha=0.5, label="before ICP (perturbed)", color="tab:red")
        ax.hist(after, bins=bins, alpha=0.7, label="after our ICP", color="tab:green")
        for k, v in peer_after.items():
            ax.hist(v[np.isfinite(v)], bins=bins, histtype="step", lw=1.5, label=f"after {k}", color=colours[k])
        for th in report["thresholds_mm"]:
            ax.axvline(th, color="grey", lw=0.6, ls="--")
        ax.set_title(f"pose refinement, {report['scene']}: {report['trials']} trials, "
                     f"0-{report['max_rot_deg']:g} deg / 0-{report['max_trans_mm']:g} mm", fontsize=9)
    else:
        e = np.asarray(s["add_mm"], np.float64)
        peer_e = {k: np.asarray(v, np.float64) for k, v in s.get("peer_add_mm", {}).items()}
        finite = np.concatenate([e, *peer_e.values()])
        finite = finite[np.isfinite(finite)]
        bins = np.logspace(np.log10(max(finite.min(), 1e-3)), np.log10(max(finite.max(), 1.0)), 30) if len(
            finite) else 10
        ax.hist(e[np.isfinite(e)], bins=bins, color="tab:green", alpha=0.7, label="ours")
        for k, v in peer_e.items():
            ax.hist(v[np.isfinite(v)], bins=bins, histtype="step", lw=1.5, label=k, color=colours[k])
        ax.axvline(report["success_threshold_mm"], color="grey", ls="--", label="10 % of diameter")
        ax.set_title(f"initial pose from scratch, {report['frames']} synthetic frames", fontsize=9)
    ax.set_xscale("log")
    ax.set_xlabel("ADD (mm)")
    ax.set_ylabel("count")
    ax.legend(fontsize=7)


def _plot_peer_bars(ax_success, ax_time, report: dict) -> None:
    """Success rates (per ADD threshold, or the one 10 %-of-diameter criterion) and median time, ours and peers."""
    peers = report["peers"]
    names = ["ours", *peers]
    refine = report["benchmark"] == "pose_refine"
    if refine:
        ths = [float(t) for t in report["thresholds_mm"]]
        rates = {"ours": [report["success_after"][t] for t in ths],
                 **{k: [p["success"][t] for t in ths] for k, p in peers.items()}}
        labels = [f"< {t:g} mm" for t in ths]
        times = [report["refine_ms"]["median"], *(p["refine_ms"]["median"] for p in peers.values())]
        unit, key = "ms per refinement (median)", "refine_ms_peer_over_ours"
    else:
        rates = {"ours": [report["success"], report["success_symmetric"]],
                 **{k: [p["success"], p["success_symmetric"]] for k, p in peers.items()}}
        labels = [f"ADD < {report['success_threshold_mm']:.1f} mm (10 % of diameter)", "same, up to symmetry"]
        times = [report["seconds_per_frame"]["median"], *(p["seconds_per_frame"]["median"] for p in peers.values())]
        unit, key = "s per frame (median)", "seconds_per_frame_peer_over_ours"
    colours = _colours(report)
    x = np.arange(len(labels))
    w = 0.8 / len(names)
    for j, n in enumerate(names):
        ax_success.bar(x + (j - (len(names) - 1) / 2) * w, rates[n], w, label=n, color=colours[n])
    ax_success.set_xticks(x, labels, fontsize=8)
    ax_success.set_ylim(0, 1.05)
    ax_success.set_ylabel("success rate")
    ax_success.legend(fontsize=7)
    ax_success.set_title("success, same frames and starts", fontsize=9)
    bars = ax_time.bar(np.arange(len(names)), times, color=[colours[n] for n in names])
    ax_time.set_xticks(np.arange(len(names)), names, fontsize=8)
    ax_time.set_ylabel(unit)
    for b, n in zip(bars, names, strict=True):
        r = report["ratios"][n][key] if n != "ours" else 1.0
        ax_time.text(b.get_x() + b.get_width() / 2, b.get_height(), f"{b.get_height():.3g}\n({r:.3g}x)" if r else "",
                     ha="center", va="bottom", fontsize=7)
    ax_time.set_title("time; (peer / ours)", fontsize=9)
