"""Logical defects (paper §3.2) seen in the colour: a part of the wrong type (its colour is another part's) or
of a wrong colour, with the frame's shading and shadows taken into account.

Rules of :func:`~twinspect.inspect.verdicts.judge_parts`, run on its :class:`~twinspect.inspect.judging.JudgeState`
after the depth rules (:mod:`~twinspect.inspect.logical`).
"""

from __future__ import annotations

import numpy as np

from twinspect.compare.deviation import linear_to_srgb
from twinspect.compare.light import LightFit
from twinspect.compare.shading import (
    PartColors,
    ShadingFit,
    cofacing_mask,
    fit_shading,
    measure_part_colors,
    shading_delta_e,
    surface_normals,
)
from twinspect.core.errors import ModelError
from twinspect.core.stats import median
from twinspect.inspect.judging import JudgeState, ramp
from twinspect.inspect.shadows import (
    facing_delta_e,
    frame_light,
    in_shadow,
    lit_pixels,
    lit_side,
    shadow_delta_e,
    shadow_fit,
)

__all__ = ["judge_colors"]

# a part within its colour tolerance but this share of it away from its own colour is looked at again where the
# frame shows shadows: repainted and in shadow, a dark bolt painted light blue reads 12 ΔE from its own
_SUSPECT_SHARE = 0.5
# ... and judged at the frame's shadow level where the light puts this share of its measured pixels in shadow
_SHADOWED_SHARE = 0.8


def _without_chroma(observed: np.ndarray, expected: list[tuple[int, int, int]]) -> bool:
    """Whether the frame's pixels ``observed`` (n, 3) uint8 (all over it: a colour camera's noise alone parts its
    channels somewhere) carry no colour while the parts expected have some: on :data:`_CHROMA_SHARE` of them the
    channels differ by at most :data:`_CHROMA_LEVELS` (a monochrome camera's image, or a white, black or grey
    one), where a part's expected colour differs by more. Hue then says nothing, and a yellow duck seen grey is
    no colour defect."""
    if not len(observed) or not any(int(max(c)) - int(min(c)) > 2 * _CHROMA_LEVELS for c in expected):
        return False
    spread = observed.max(axis=1).astype(np.int16) - observed.min(axis=1).astype(np.int16)
    return float(np.quantile(spread, _CHROMA_SHARE)) <= _CHROMA_LEVELS


# a frame whose channels differ by at most this many levels (0-255) on this share of its pixels has no colour
_CHROMA_LEVELS = 3
_CHROMA_SHARE = 0.99


def _colour_tolerance(base: float, factor: float, own: list[float]) -> float:
    """The ΔE up to which a part's colour is its own: the config's, or ``factor`` times the median ΔE of the
    measured parts from their own colours where the frame's colours agree with the twin less well (real light,
    scanned textures: with three or more parts measured)."""
    if factor <= 0 or len(own) < 3:
        return base
    return max(base, factor * float(median(own)))


def _measure(st: JudgeState, win: tuple[slice, slice], mask: np.ndarray, fallback: PartColors | None = None
             ) -> tuple[PartColors, ShadingFit, dict[int, tuple[float, dict[int, float]]]]:
    """The parts' colours over ``mask`` (window coordinates), the frame's shading fit over them, and per part not
    decided yet its ΔE from its own colour and from each interchangeable part's (similar surface area, other type).
    With ``fallback``, a part with too few pixels in ``mask`` takes its colour from there."""
    cfg, model = st.cfg, st.model
    nominal = np.array([p.color_rgb for p in model.parts], np.uint8)
    meas = measure_part_colors(st.frame.rgb[win], st.render.rgb[win], st.cmp.judged_part_id[win], mask, nominal,
                               cfg.color_space, cfg.min_color_px)
    if fallback is not None:
        gone = ~np.all(np.isfinite(meas.observed), axis=1)
        meas = PartColors(np.where(gone[:, None], fallback.observed, meas.observed),
                          np.where(gone[:, None], fallback.albedo, meas.albedo),
                          np.where(gone[:, None], fallback.saturated, meas.saturated),
                          np.where(gone, fallback.pixels, meas.pixels), meas.space)
    # parts already judged (missing, moved, deformed) do not show their albedo: not fitted, not judged
    fit_obs = meas.observed.copy()
    unknown = [p for p, part in enumerate(model.parts) if not part.color_known]  # a mesh without colours
    for p in [*st.verdict, *unknown]:
        fit_obs[p] = np.nan
    if fallback is not None:
        fit_obs[gone] = np.nan  # the shaded ones do not bend the fit of the lit surfaces
    if cfg.gain_reference_part is not None:
        ref = fit_obs[cfg.gain_reference_part].copy()
        fit_obs[:] = np.nan
        fit_obs[cfg.gain_reference_part] = ref
    fit = fit_shading(meas.albedo, fit_obs, meas.saturated, pixels=meas.pixels,
                      delta_e_tolerance=cfg.color_tolerance_delta_e, lightness_weight=cfg.color_lightness_weight,
                      space=cfg.color_space, max_highlight=cfg.color_max_highlight)
    areas = np.bincount(model.face_part, weights=model.face_areas_mm2, minlength=st.n)
    measured: dict[int, tuple[float, dict[int, float]]] = {}
    for p in range(st.n):
        if p in st.verdict:
            continue
        if not model.parts[p].color_known:
            st.evidence[p].update(color_reason="colour not judged: the model gives none for this part (its mesh "
                                               "carries no colour)")
            continue
        if not np.all(np.isfinite(meas.observed[p])):
            st.evidence[p].update(color_px=int(meas.pixels[p]),
                                  color_reason=f"colour not judged: {int(meas.pixels[p])} co-facing pixels")
            continue
        part = model.parts[p]
        cands = [q for q in range(st.n) if q != p and model.parts[q].type != part.type and q not in unknown
                 and abs(areas[q] - areas[p]) <= cfg.type_area_tolerance * max(areas[p], 1e-9)]
        des = shading_delta_e(fit, meas.observed[p], meas.saturated[p], meas.albedo[[p, *cands]],
                              cfg.color_lightness_weight)
        measured[p] = (float(des[0]), {q: float(d) for q, d in zip(cands, des[1:], strict=True)})
    return meas, fit, measured


def _other_shape_colour(st: JudgeState, fit: ShadingFit, meas: PartColors, p: int, de_own: float, tol: float
                        ) -> tuple[str, float] | None:
    """The type (of another shape: not interchangeable) whose colour part ``p`` shows, as a ``type`` by colour
    would need it (within ``tol`` and at most ``type_match_ratio`` of its ΔE from its own), and that ΔE."""
    own = st.model.parts[p].type
    reps: dict[str, int] = {}
    for q, part in enumerate(st.model.parts):
        if part.type != own and part.color_known:
            reps.setdefault(part.type, q)
    if not reps:
        return None
    des = shading_delta_e(fit, meas.observed[p], meas.saturated[p], meas.albedo[list(reps.values())],
                          st.cfg.color_lightness_weight)
    k = int(np.argmin(des))
    if des[k] <= tol and des[k] <= st.cfg.type_match_ratio * de_own:
        return list(reps)[k], float(des[k])
    return None


def judge_colors(st: JudgeState) -> None:
    """``type`` / ``color``: the part's apparent albedo under the frame's fitted shading is not its own.

    Colours are measured on co-facing, depth-agreeing pixels (:mod:`~twinspect.compare.shading`); the shading
    (gain + highlight) is fitted over all parts not decided yet, robustly, so a wrong colour does not bend it.
    A part far from its own colour that matches an interchangeable part's (similar surface area, other type)
    is ``type``; otherwise ``color``.
    """
    cfg, cmp, render, frame, model = st.cfg, st.cmp, st.render, st.frame, st.model
    if cfg.gain_reference_part is not None and not 0 <= cfg.gain_reference_part < st.n:
        raise ModelError(f"gain_reference_part {cfg.gain_reference_part} is not a part of '{model.name}'")
    base = cmp.agreeing & (cmp.judged_part_id >= 0) & ~cmp.nearer & ~cmp.farther
    if not base.any():
        return
    if _without_chroma(frame.rgb[::4, ::4].reshape(-1, 3), [p.color_rgb for p in model.parts if p.color_known]):
        for p in range(st.n):
            if p not in st.verdict:
                st.evidence[p].update(color_reason="colour not judged: the frame carries no colour (its channels "
                                                   "agree all over it: a monochrome or grey image)")
        return
    ys, xs = np.nonzero(render.mask)
    win = (slice(int(ys.min()), int(ys.max()) + 1), slice(int(xs.min()), int(xs.max()) + 1))
    normals = surface_normals(render.depth_mm[win], frame.intrinsics, offset=(int(ys.min()), int(xs.min())))
    cofacing, dominant = cofacing_mask(normals, base[win], cfg.color_normal_tolerance_deg)
    meas, fit, measured = _measure(st, win, cofacing)
    tol = _colour_tolerance(cfg.color_tolerance_delta_e, cfg.color_spread_factor, [m[0] for m in measured.values()])
    light: LightFit | None = None  # the frame's light, fitted once when a part's colour fails
    light_tried = False
    if st.occluder is not None and any(m[0] > max(tol, st.colour_tolerances.get(p, 0.0)) for p, m in measured.items()):
        light_tried = True
        light = frame_light(st, win, normals, base[win], st.occluder)
        if light is not None:
            # shadows bend the one shading gain (half the parts lit, half not): measured again on the lit pixels
            # only, the parts with too few of them keeping their colour over all (the shadow test judges them)
            lit = cofacing & lit_pixels(st, win, light)
            meas2, fit2, measured2 = _measure(st, win, lit, fallback=meas)
            if fit2.residual < fit.residual:
                for p in measured2:
                    st.evidence[p].update(color_on_lit_pixels=bool(meas2.pixels[p] != meas.pixels[p]),
                                          frame_light=light.to_dict())
                meas, fit, measured = meas2, fit2, measured2
                tol = _colour_tolerance(cfg.color_tolerance_delta_e, cfg.color_spread_factor,
                                        [m[0] for m in measured.values()])
    best_of: dict[int, int] = {}
    base_tol = tol
    for p, (de_own, de_other) in measured.items():
        part = model.parts[p]
        tol = max(base_tol, st.colour_tolerances.get(p, 0.0))
        best = min(de_other, key=lambda q: de_other[q]) if de_other else None
        app = np.clip(fit.apparent_albedo(meas.observed[p]), 0.0, 1.0)
        app = app if fit.space == "srgb" else linear_to_srgb(app)
        info = {"observed_color_rgb": [int(round(255 * float(v))) for v in app],
                "expected_color_rgb": [int(c) for c in part.color_rgb], "delta_e_own": de_own,
                "color_px": int(meas.pixels[p]), "saturated_channels": int(meas.saturated[p].sum()),
                "shading_gain": [float(g) for g in fit.gain], "highlight": fit.highlight,
                "color_fit_weight": float(fit.weights[p]), "color_tolerance_delta_e": tol}
        if best is not None:
            info.update(best_match_part=model.parts[best].name, delta_e_best_match=de_other[best])
        st.evidence[p].update(info)
        if de_own <= tol:
            if st.occluder is not None and de_own >= _SUSPECT_SHARE * tol:
                if light is None and not light_tried:
                    light_tried = True
                    light = frame_light(st, win, normals, base[win], st.occluder)
                if light is not None:
                    _judge_in_shadow(st, fit, meas, light, p, normals, win, cofacing, tol, de_own, de_other)
            continue
        if st.occluder is not None:
            if light is None and not light_tried:
                light_tried = True
                light = frame_light(st, win, normals, base[win], st.occluder)
            if light is not None:
                measured_px = np.zeros(st.shape, bool)
                measured_px[win] = cofacing & (cmp.judged_part_id[win] == p)
                de_shadow, figures = shadow_delta_e(st, fit, light, measured_px, meas.albedo[p],
                                                    meas.saturated[p], meas.observed[p])
                st.evidence[p].update(shadow=figures)
                # shadow must explain the colour within the configured tolerance (not one widened by a frame whose
                # colours all disagree: a bad shading fit), and better than another part's colour does (a swap)
                explains = de_shadow <= min(tol, cfg.color_tolerance_delta_e)
                if explains and (best is None or de_shadow < de_other[best]):
                    st.evidence[p].update(color_reason=f"colour ΔE {de_own:.1f} from its own, but it is in shadow "
                                                       f"(ΔE {de_shadow:.1f} at the frame's shadow level)")
                    continue
                others = list(de_other)
                facing = facing_delta_e(st, fit, light, measured_px, normals, win, dominant,
                                        meas.albedo[[p, *others]])
                if facing is not None:
                    des, facing_figures = facing
                    st.evidence[p]["shadow"].update(facing_figures)
                    if des[0] <= min(tol, cfg.color_tolerance_delta_e) and (not others or des[0] < des[1:].min()):
                        st.evidence[p].update(color_reason=f"colour ΔE {de_own:.1f} from its own, but it faces the "
                                                           f"frame's light more or less than the surfaces the "
                                                           f"shading is fitted on (ΔE {des[0]:.1f} where lit as "
                                                           f"it faces)")
                        continue
        if best is not None and de_other[best] <= tol and de_other[best] <= cfg.type_match_ratio * de_own:
            best_of[p] = best
            st.decide(p, "type", ramp(de_own - de_other[best], 0.0, 2 * tol), st.expected[p],
                      reason=f"colour matches {model.parts[best].name} (ΔE {de_other[best]:.1f}) not its own "
                             f"(ΔE {de_own:.1f})")
        else:
            match = _other_shape_colour(st, fit, meas, p, de_own, tol)
            said = (f"matches {match[0]}'s (ΔE {match[1]:.1f}), a part of another shape" if match is not None
                    else "matches no other part")
            if match is not None:  # the swap check tries that shape in its place (a trade)
                st.evidence[p].update(color_matches_type=match[0], delta_e_color_match=match[1])
            st.decide(p, "color", ramp(de_own, tol, 3 * tol), st.expected[p],
                      reason=f"colour ΔE {de_own:.1f} from its own (tolerance {tol:.1f}), {said}")
    for p, q in best_of.items():
        if best_of.get(q) == p:  # each shows the other's colour: a swap
            verdict, score, mask, extra = st.verdict[p]
            st.verdict[p] = (verdict, score, mask, {**extra, "swapped_with": model.parts[q].name})


def _judge_in_shadow(st: JudgeState, fit: ShadingFit, meas: PartColors, light: LightFit, p: int,
                     normals: np.ndarray, win: tuple[slice, slice], cofacing: np.ndarray, tol: float, de_own: float,
                     de_other: dict[int, float]) -> None:
    """A part near enough its own lit colour that the light puts in shadow: it is judged at the frame's shadow
    level (its own colour there, and an interchangeable part's). Brighter than its own colour in shadow by more
    than the tolerance, and of another hue (half the tolerance away in chroma alone), it is ``color`` (``type``
    where another part's colour in shadow matches). Partly lit, its lit side (:func:`~twinspect.inspect.shadows.
    lit_side`) is judged alone at the lit level, with the same two conditions."""
    cfg = st.cfg
    dark = shadow_fit(fit, light)
    if dark is None:
        return
    measured = np.zeros(st.shape, bool)
    measured[win] = cofacing & (st.cmp.judged_part_id[win] == p)
    assert st.occluder is not None
    at, shadowed = in_shadow(st, light, measured, normals, win, st.occluder)
    share = float(np.count_nonzero(shadowed) / max(len(shadowed), 1))
    others = list(de_other)
    des = shading_delta_e(dark, meas.observed[p], meas.saturated[p], meas.albedo[[p, *others]],
                          cfg.color_lightness_weight)
    de_dark = float(des[0])
    # the hue must differ too: only brighter than its shadow allows, in its own hue, a part may catch light the
    # twin does not know of (a highlight, light bounced off a neighbour)
    de_hue = float(shading_delta_e(fit, meas.observed[p], meas.saturated[p], meas.albedo[[p]], 0.0)[0])
    figures: dict[str, float] = {"in_shadow": round(share, 3), "shadow_level": round(light.shadow_level, 4),
                                 "delta_e_in_shadow": round(de_dark, 3), "delta_e_hue": round(de_hue, 3)}
    st.evidence[p].update(shadow=figures)
    if share >= _SHADOWED_SHARE and de_dark > tol and de_hue >= _SUSPECT_SHARE * tol:
        _decide_colour(st, p, des, others, tol,
                       f"in the frame's shadow its colour is ΔE {de_dark:.1f} from its own (lit, ΔE {de_own:.1f})")
        return
    # mostly in shadow, the rest lit: the median is the shadow's, and a repaint shows on the lit side alone (an
    # olive bolt in the housing's shadow but for a corner reads as its own dark grey darkened)
    cast = np.zeros(st.shape, bool)
    cast[at[0][shadowed], at[1][shadowed]] = True
    side = lit_side(st, fit, light, measured, cast)
    if side is None:
        return
    lit, sat = side
    des_lit = shading_delta_e(fit, lit, sat, meas.albedo[[p, *others]], cfg.color_lightness_weight)
    hue_lit = float(shading_delta_e(fit, lit, sat, meas.albedo[[p]], 0.0)[0])
    figures.update(delta_e_lit_side=round(float(des_lit[0]), 3), delta_e_lit_side_hue=round(hue_lit, 3))
    if des_lit[0] <= tol or hue_lit < _SUSPECT_SHARE * tol:
        return
    _decide_colour(st, p, des_lit, others, tol,
                   f"its lit side is ΔE {float(des_lit[0]):.1f} from its own colour (all of it, mostly in the "
                   f"frame's shadow, ΔE {de_own:.1f})")


def _decide_colour(st: JudgeState, p: int, des: np.ndarray, others: list[int], tol: float, said: str) -> None:
    """``color`` for part ``p`` at ΔE ``des[0]`` from its own colour, or ``type`` where another part's colour
    (``des[1:]``, of the parts ``others``) matches (within ``tol`` and ``type_match_ratio`` of its own ΔE)."""
    k = int(np.argmin(des[1:])) if others else -1
    if k >= 0 and des[1 + k] <= tol and des[1 + k] <= st.cfg.type_match_ratio * float(des[0]):
        q = others[k]
        st.decide(p, "type", ramp(float(des[0]) - float(des[1 + k]), 0.0, 2 * tol), st.expected[p],
                  reason=f"{said}, and matches {st.model.parts[q].name}'s there (ΔE {float(des[1 + k]):.1f})")
    else:
        st.decide(p, "color", ramp(float(des[0]), tol, 3 * tol), st.expected[p],
                  reason=f"{said}, matches no other part")
