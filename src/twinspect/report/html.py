"""Self-contained HTML report (Jinja2 templates, images copied beside the pages, no network).

Verdicts are shown as on the live station page of ``twinspect serve`` (the same :mod:`~twinspect.report.words`
and the same template macros, ``templates/_verdicts.html``): a banner per scene and per frame, defects first,
the evidence in words, and a zoomed crop of each defect beside the full frame.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from twinspect.report.words import VERDICT_LABELS

__all__ = ["build_report", "VERDICT_LABELS"]

FRAME_IMAGES = (("rgb", "camera RGB"), ("render", "twin render (albedo at the estimated pose)"),
                ("depth_dev", "depth deviation |Δdepth| [mm]"), ("color_dev", "colour deviation ΔE (CIELAB)"))
OVERLAY_CAPTION = "defects found, with the parts named"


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


def _predicted_defects(scene_dir: Path) -> dict[int, list[Any]]:
    """The predicted defect annotations of a scene (``defects.json`` of the predictions), by image id."""
    from twinspect.annotations import read_defects

    path = scene_dir / "defects.json"
    if not path.is_file():
        return {}
    out: dict[int, list[Any]] = {}
    for a in read_defects(path).annotations:
        out.setdefault(a.image_id, []).append(a)
    return out


def _crops(res: dict, anns: list[Any], rgb_path: Path, out_img: Path, key: str) -> list[dict[str, str]]:
    """A zoomed crop of the camera image around each predicted defect of the frame (written into ``out_img``)."""
    if not anns or not rgb_path.is_file():
        return []
    from twinspect.annotations.masks import segmentation_to_mask
    from twinspect.io.images import read_rgb
    from twinspect.report.figures import defect_crop_png
    from twinspect.report.words import evidence_words

    rgb = read_rgb(rgb_path)
    h, w = rgb.shape[:2]
    by_part = {int(v["part_index"]): v for v in res["verdicts"]}
    crops = []
    for a in anns:
        v = by_part.get(int(a.part.index))
        if v is None or v["verdict"] in ("ok", "unknown"):
            continue
        mask = segmentation_to_mask(a.segmentation, h, w)
        name = f"{key}_crop_{a.part.name}_{v['verdict']}.png"
        _, zoom = defect_crop_png(rgb, mask, v["verdict"], out_img / name)
        crops.append({"src": f"../img/{name}", "caption": f"{evidence_words(v)} (zoom {zoom:.1f}x)"})
    return crops


def _frame_page(env, res: dict, pred_scene: Path, anns: list[Any], out_dir: Path, key: str, name: str) -> str:
    from twinspect import __version__
    from twinspect.report.words import banner_view, part_rows

    im = key.split("_v")[-1]
    images, overlay = [], None
    for kind, caption in (*FRAME_IMAGES, ("overlay", OVERLAY_CAPTION)):
        src = pred_scene / "images" / f"{im}_{kind}.png"
        if src.is_file():
            shutil.copyfile(src, out_dir / "img" / f"{key}_{kind}.png")
            entry = {"src": f"../img/{key}_{kind}.png", "caption": caption}
            if kind == "overlay":
                overlay = entry
            else:
                images.append(entry)
    crops = _crops(res, anns, pred_scene / "images" / f"{im}_rgb.png", out_dir / "img", key)
    add = res.get("add_mm")
    return env.get_template("frame.html").render(
        root="../", version=__version__, name=name, images=images, overlay=overlay, crops=crops,
        banner=banner_view(res["verdicts"]), verdicts=part_rows(res["verdicts"]),
        truth=", ".join(res.get("ground_truth", [])) or "defect-free",
        pose_status=res.get("pose_status", "?"), pose_source=res.get("pose_source", "?"),
        add=_fmt(add, 2) if add is not None else None,
        timings=[(k, _fmt(float(v), 1)) for k, v in res.get("timings_ms", {}).items()])


def _frames(env, predictions: Path, out_dir: Path, max_frames: int | None
            ) -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[float]]:
    """Write one page per frame; returns the frame rows, the scene rows (views combined) and the ADDs."""
    from twinspect.io.atomic import atomic_write_text
    from twinspect.report.words import banner_view, combine_views, defect_summary, evidence_words, ordered

    frames: list[dict[str, Any]] = []
    scenes: dict[str, dict[str, Any]] = {}
    adds: list[float] = []
    predicted: dict[str, dict[int, list[Any]]] = {}
    for res_path in sorted((predictions / "scenes").glob("*/results/*.json")):
        if max_frames is not None and len(frames) >= max_frames:
            break
        res = json.loads(res_path.read_text())
        scene, im = res_path.parent.parent.name, res_path.stem
        if scene not in predicted:
            predicted[scene] = _predicted_defects(predictions / "scenes" / scene)
        name, key = f"scene {scene} view {im}", f"s{scene}_v{im}"
        anns = predicted[scene].get(int(res.get("im_id", int(im))), [])
        page = _frame_page(env, res, predictions / "scenes" / scene, anns, out_dir, key, name)
        atomic_write_text(out_dir / "frames" / f"{key}.html", page)
        truth = ", ".join(res.get("ground_truth", [])) or "defect-free"
        if res.get("add_mm") is not None:
            adds.append(float(res["add_mm"]))
        frame = {"href": f"frames/{key}.html", "name": name, "truth": truth, "view": int(im),
                 "banner": banner_view(res["verdicts"]), "found": defect_summary(res["verdicts"]) or "all ok",
                 "add": _fmt(res.get("add_mm"), 2)}
        frames.append(frame)
        entry = scenes.setdefault(scene, {"scene": scene, "frames": [], "views": [], "truth": set()})
        entry["frames"].append(frame)
        entry["views"].append(res["verdicts"])
        entry["truth"].update(res.get("ground_truth", []))
    rows = []
    for scene, entry in scenes.items():
        combined = combine_views(entry["views"])
        rows.append({"scene": scene, "frames": entry["frames"], "banner": banner_view(combined),
                     "truth": ", ".join(sorted(entry["truth"])) or "defect-free",
                     "defects": [evidence_words(v) for v in ordered(combined)
                                 if v["verdict"] not in ("ok", "unknown")]})
    return frames, rows, adds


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
    frames, scenes, adds = _frames(env, predictions, out_dir, max_frames)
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
        peak_rss=_fmt(ev.get("peak_rss_mb"), 0), bench_plot=bench, frames=frames, scenes=scenes)
    return atomic_write_text(out_dir / "index.html", page)
