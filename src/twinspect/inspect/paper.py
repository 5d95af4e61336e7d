"""The paper's method as a baseline: per-pixel deviations of eq. 1 (depth, L1) and eq. 2 (CIELAB, Euclidean)
against fixed thresholds, without a sensor model, occlusion reasoning, edge bands or shading model.

Araya-Martinez et al. (2025) threshold the depth and colour disparity images and compare the masks with the
annotations (Table 1: existence from the depth disparity, colour from the colour disparity); they give no
threshold values and do not classify further. Our reading, per part of the twin: most of its pixels farther or
nearer than the depth threshold: ``existence``; a connected deviating region of enough pixels: ``deformation``
(nearer) or ``crack`` (farther); most of its pixels beyond the colour threshold: ``color``; else ``ok``. The
paper's pipeline never says ``position`` or ``type``.
"""

from __future__ import annotations

from types import MappingProxyType

import numpy as np

from twinspect.cad.model import TwinModel
from twinspect.compare.deviation import rgb_to_lab
from twinspect.core.frame import RGBDFrame
from twinspect.inspect.config import PaperMethodConfig
from twinspect.inspect.verdicts import PartVerdict, Verdict
from twinspect.render.base import Render

__all__ = ["judge_parts_paper"]


def _verdict(p: int, model: TwinModel, verdict: Verdict, score: float, mask: np.ndarray, reason: str
             ) -> PartVerdict:
    part = model.parts[p]
    return PartVerdict(p, part.name, part.type, verdict, float(np.clip(score, 0.0, 1.0)),
                       MappingProxyType({"reason": reason, "method": "paper"}), mask)


def judge_parts_paper(render: Render | None, frame: RGBDFrame, model: TwinModel,
                      config: PaperMethodConfig | None = None) -> list[PartVerdict]:
    """One verdict per part by the paper's thresholded disparity images (see the module docstring)."""
    import cv2

    cfg = config or PaperMethodConfig()
    shape = frame.depth_mm.shape
    if render is None:
        return [_verdict(p.index, model, "unknown", 0.0, np.zeros(shape, bool), "no twin render (pose failed)")
                for p in model.parts]
    valid = (render.depth_mm > 0) & (frame.depth_mm > 0)
    signed = np.where(valid, frame.depth_mm - render.depth_mm, 0.0)
    depth_dev = valid & (np.abs(signed) > cfg.depth_mm)
    lab_r = rgb_to_lab(render.rgb)
    lab_f = rgb_to_lab(frame.rgb)
    colour_dev = render.mask & (np.linalg.norm(lab_r - lab_f, axis=-1) > cfg.delta_e)
    out = []
    for part in model.parts:
        p = part.index
        mine = render.part_id == p
        n = int(np.count_nonzero(mine & valid))
        if not mine.any() or n == 0:
            out.append(_verdict(p, model, "unknown", 0.0, mine, "not in view"))
            continue
        dev = depth_dev & mine
        frac = np.count_nonzero(dev) / n
        if frac >= cfg.part_fraction:
            out.append(_verdict(p, model, "existence", frac, mine, f"depth deviates on {frac:.0%} of its pixels"))
            continue
        n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(dev.astype(np.uint8), connectivity=8)
        big = [k for k in range(1, n_lab) if stats[k, cv2.CC_STAT_AREA] >= cfg.min_region_px]
        if big:
            region = np.isin(labels, big)
            nearer = float(np.mean(signed[region])) < 0
            out.append(_verdict(p, model, "deformation" if nearer else "crack", 1.0, region,
                                f"{int(region.sum())} px deviate by more than {cfg.depth_mm:g} mm"))
            continue
        cfrac = np.count_nonzero(colour_dev & mine) / max(int(np.count_nonzero(mine)), 1)
        if cfrac >= cfg.part_fraction:
            out.append(_verdict(p, model, "color", cfrac, mine, f"colour deviates on {cfrac:.0%} of its pixels"))
            continue
        out.append(_verdict(p, model, "ok", 1.0 - frac, np.zeros(shape, bool), "ok"))
    return out
