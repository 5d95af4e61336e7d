"""Self-contained HTML report (Jinja2 templates, images copied beside the pages, no network)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["build_report", "VERDICT_LABELS"]

VERDICT_LABELS = {"ok": "ok", "existence": "missing", "position": "misplaced", "type": "wrong type",
                  "color": "wrong colour", "deformation": "deformation", "crack": "crack", "unknown": "unknown"}
FRAME_IMAGES = (("rgb", "camera RGB"), ("render", "twin render (albedo at the estimated pose)"),
                ("depth_dev", "depth deviation |Δdepth| [mm]"), ("color_dev", "colour deviation ΔE (CIELAB)"),
                ("overlay", "defects found, with the parts named"))


def _fmt(x, nd=3):
    if x is None:
        return "-"
    if isinstance(x, float):
        if not np.isfinite(x):
            return "-"
        return f"{x:.{nd}f}"
    return str(x)


def _env():
    from jinja2 import Environment, PackageLoader, select_autoescape

    return Environment(loader=PackageLoader("twinspect.report", "templates"), autoescape=select_autoescape())


def build_report(dataset: str | os.PathLike[str], predictions: str | os.PathLike[str], evaluation: dict,
                 out_dir: str | os.PathLike[str], bench_plot: str | os.PathLike[str] | None = None,
                 max_frames: int | None = None) -> Path:
    """Write ``out_dir/index.html`` (summary) and ``out_dir/frames/*.html`` (one per frame); return index path."""
    from twinspect import __version__
    from twinspect.io.atomic import atomic_write_text
    from twinspect.report.figures import histogram_png

    dataset, predictions, out_dir = Path(dataset), Path(predictions), Path(out_dir)
    (out_dir / "img").mkdir(parents=True, exist_ok=True)
    (out_dir / "frames").mkdir(parents=True, exist_ok=True)
    env = _env()
    frames: list[dict[str, Any]] = []
    adds = []
    for res_path in sorted((predictions / "scenes").glob("*/results/*.json")):
        if max_frames is not None and len(frames) >= max_frames:
            break
        res = json.loads(res_path.read_text())
        scene, im = res_path.parent.parent.name, res_path.stem
        name = f"scene {scene} view {im}"
        key = f"s{scene}_v{im}"
        images = []
        for kind, caption in FRAME_IMAGES:
            src = predictions / "scenes" / scene / "images" / f"{im}_{kind}.png"
            if src.is_file():
                shutil.copyfile(src, out_dir / "img" / f"{key}_{kind}.png")
                images.append({"src": f"../img/{key}_{kind}.png", "caption": caption})
        truth = ", ".join(res.get("ground_truth", [])) or "defect-free"
        found = [f"{v['part_name']}: {VERDICT_LABELS.get(v['verdict'], v['verdict'])}" for v in res["verdicts"]
                 if v["verdict"] not in ("ok",)]
        add = res.get("add_mm")
        if add is not None:
            adds.append(add)
        verdicts = [{"part_name": v["part_name"], "part_type": v.get("part_type", ""),
                     "label": VERDICT_LABELS.get(v["verdict"], v["verdict"]),
                     "css": "ok" if v["verdict"] == "ok" else ("unknown" if v["verdict"] == "unknown" else "defect"),
                     "score": _fmt(float(v.get("score", 0.0)), 2),
                     "evidence": ", ".join(f"{k}={_fmt(x, 2)}" for k, x in sorted(v.get("evidence", {}).items())
                                           if isinstance(x, int | float | str))}
                    for v in res["verdicts"]]
        page = env.get_template("frame.html").render(
            root="../", version=__version__, name=name, images=images, verdicts=verdicts, truth=truth,
            pose_status=res.get("pose_status", "?"), pose_source=res.get("pose_source", "?"),
            add=_fmt(add, 2) if add is not None else None,
            timings=[(k, _fmt(float(v), 1)) for k, v in res.get("timings_ms", {}).items()])
        atomic_write_text(out_dir / "frames" / f"{key}.html", page)
        frames.append({"href": f"frames/{key}.html", "name": name, "truth": truth,
                       "found": "; ".join(found) or "all ok", "add": _fmt(add, 2)})
    pose_hist = None
    if adds:
        histogram_png({"estimated pose": np.asarray(adds)}, out_dir / "img" / "pose_add_hist.png",
                      "ADD to ground truth [mm]", "pose error of the estimated poses")
        pose_hist = "img/pose_add_hist.png"
    bench = None
    if bench_plot is not None and Path(bench_plot).is_file():
        shutil.copyfile(bench_plot, out_dir / "img" / "render_bench.png")
        bench = "img/render_bench.png"
    ev = evaluation
    cats = []
    per = ev["verdicts"]["per_category"]
    for c in ("existence", "position", "type", "color", "deformation", "crack"):
        iou = ev["mean_iou"].get(c, {})
        cats.append({"name": c, "iou": _fmt(iou.get("mean_iou")), "n_images": iou.get("n_images", 0),
                     "precision": _fmt(per[c]["precision"]), "recall": _fmt(per[c]["recall"]),
                     "f1": _fmt(per[c]["f1"]), "support": per[c]["support"]})
    page = env.get_template("index.html").render(
        root="", version=__version__, dataset=ev["dataset"], n_scenes=ev["n_scenes"], n_frames=ev["n_frames"],
        categories=cats, mean_f1=_fmt(ev["verdicts"]["mean_f1"]),
        false_rate=_fmt(ev["defect_free_frames_with_false_defect"]), n_clean=ev["defect_free_frames"],
        scene_acc=_fmt(ev["scene_part_accuracy"]), labels=ev["verdicts"]["labels"],
        confusion=ev["verdicts"]["confusion"],
        pose={k: _fmt(v) for k, v in ev["pose"].items()}, pose_hist=pose_hist,
        timings=[(k, {kk: _fmt(vv, 1) for kk, vv in v.items()}) for k, v in ev["latency_ms"].items()],
        peak_rss=_fmt(ev.get("peak_rss_mb"), 0), bench_plot=bench, frames=frames)
    return atomic_write_text(out_dir / "index.html", page)
