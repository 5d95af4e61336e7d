"""Verdicts in words: the banner (PASS / FAIL / CANNOT TELL), defects first, each part's evidence as a sentence.

One module for every place a person reads verdicts: the HTML report of ``evaluate`` / ``demo``
(:mod:`twinspect.report.html`) and the live station page of ``twinspect serve`` (:mod:`twinspect.serve`). It works
on the JSON form of the verdicts (``result.json``: ``part_name``, ``part_type``, ``verdict``, ``score``,
``evidence``), so it needs neither the pipeline nor its images. Pure Python, no heavy imports.

Examples of the sentences::

    coil_08 is 6.5 mm from its place (tolerance 2 mm)
    coil_03 is missing: the surface behind it shows on 97 % of its place
    coil_05 has extra material: 0.42 cm³, standing up to 3.1 mm out
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["VERDICT_LABELS", "PASS", "FAIL", "CANNOT_TELL", "banner", "banner_view", "combine_views",
           "evidence_words", "ordered", "part_rows", "defect_summary", "verdict_css"]

VERDICT_LABELS = {"ok": "ok", "existence": "missing", "position": "misplaced", "type": "wrong type",
                  "color": "wrong colour", "deformation": "deformation", "crack": "crack", "unknown": "unknown"}
PASS, FAIL, CANNOT_TELL = "PASS", "FAIL", "CANNOT TELL"
_BANNER_CSS = {PASS: "pass", FAIL: "fail", CANNOT_TELL: "cannot"}


def _is_defect(v: Mapping[str, Any]) -> bool:
    return v.get("verdict") not in ("ok", "unknown")


def verdict_css(verdict: str) -> str:
    """CSS class of a verdict: ``ok``, ``unknown`` or ``defect``."""
    return verdict if verdict in ("ok", "unknown") else "defect"


def banner(verdicts: Sequence[Mapping[str, Any]]) -> str:
    """``FAIL`` when a part is defective, else ``CANNOT TELL`` when a part could not be judged (or there are no
    verdicts), else ``PASS``: a station only passes an assembly whose every part was seen to be right."""
    if any(_is_defect(v) for v in verdicts):
        return FAIL
    if not verdicts or any(v.get("verdict") == "unknown" for v in verdicts):
        return CANNOT_TELL
    return PASS


def banner_view(verdicts: Sequence[Mapping[str, Any]]) -> dict[str, str]:
    """The banner word, its CSS class and one line saying why, e.g. ``1 defect: coil_04 misplaced``."""
    word = banner(verdicts)
    defects = [v for v in verdicts if _is_defect(v)]
    unknown = [v for v in verdicts if v.get("verdict") == "unknown"]
    if word == FAIL:
        line = f"{len(defects)} defect{'s' * (len(defects) != 1)}: {defect_summary(verdicts)}"
    elif word == CANNOT_TELL and not verdicts:
        line = "no verdicts"
    elif word == CANNOT_TELL:
        reasons = sorted({str(v.get("evidence", {}).get("reason", "")) for v in unknown} - {""})
        why = f" ({reasons[0]})" if len(reasons) == 1 else ""
        line = (f"{len(unknown)} of {len(verdicts)} parts could not be judged{why}" if len(unknown) < len(verdicts)
                else f"no part could be judged{why}")
    else:
        line = f"all {len(verdicts)} parts as the twin"
    return {"text": word, "css": _BANNER_CSS[word], "line": line}


def _rank(v: Mapping[str, Any]) -> tuple[int, float, int]:
    kind = 0 if _is_defect(v) else (1 if v.get("verdict") == "unknown" else 2)
    return kind, -float(v.get("score", 0.0)) if kind == 0 else 0.0, int(v.get("part_index", 0))


def ordered(verdicts: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """Defects first (most certain first), then the parts that could not be judged, then the good ones."""
    return sorted(verdicts, key=_rank)


def combine_views(views: Sequence[Sequence[Mapping[str, Any]]]) -> list[dict[str, Any]]:
    """One verdict per part over the views of a scene: a defect seen in any view (the most certain one), else
    ``ok`` where a view judged the part, else ``unknown``. Each verdict gains ``view``: the view it came from."""
    best: dict[int, tuple[tuple[int, float], dict[str, Any]]] = {}
    for k, verdicts in enumerate(views):
        for v in verdicts:
            kind = 2 if _is_defect(v) else (0 if v.get("verdict") == "unknown" else 1)
            key = (kind, float(v.get("score", 0.0)))
            p = int(v.get("part_index", 0))
            if p not in best or key > best[p][0]:
                best[p] = (key, {**v, "view": k})
    return [best[p][1] for p in sorted(best)]


def _num(x: Any) -> float | None:
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _pct(x: Any) -> str:
    f = _num(x)
    return "?" if f is None else f"{100 * f:.0f} %"


def _mm(x: Any) -> str:
    f = _num(x)
    return "?" if f is None else f"{f:.1f} mm"


def _local_fit_words(name: str, ev: Mapping[str, Any], beyond: bool) -> str:
    """``coil_08 is 6.5 mm from its place (tolerance 2 mm)``, with the rotation when it matters."""
    off, tol = _num(ev.get("local_offset_mm", ev.get("offset_mm"))), _num(ev.get("tolerance_mm"))
    rot, tol_deg = _num(ev.get("local_rotation_deg", ev.get("rotation_deg"))), _num(ev.get("tolerance_deg"))
    text = f"{name} is {_mm(off)} from its place" + (f" (tolerance {tol:g} mm)" if tol is not None else "")
    if rot is not None and tol_deg is not None and (rot > tol_deg or (beyond and off is not None and tol is not None
                                                                      and off <= tol)):
        text += f", turned {rot:.1f}° (tolerance {tol_deg:g}°)"
    return text


def _position_words(name: str, ev: Mapping[str, Any]) -> str:
    reason = str(ev.get("reason", ""))
    if "tolerance_mm" in ev and ev.get("local_fit_ok") and "offset_mm" in ev and "rotation_deg" in ev:
        return _local_fit_words(name, ev, beyond=True)
    if "lower" in reason:
        return f"{name} sits {_mm(abs(_num(ev.get('offset_mm')) or 0.0))} lower than its place"
    if "offset_mm" not in ev and "width_mm" in ev:
        return (f"{name} is not in its place: the surface behind it shows in a band {_mm(ev.get('width_mm'))} wide "
                f"and the part is not seen nearby")
    return (f"{name} is moved or turned: {_pct(ev.get('far_fraction'))} of its place is empty and the part shows "
            f"next to it (its centre {_mm(ev.get('offset_mm'))} off)")


def _type_words(name: str, ev: Mapping[str, Any]) -> str:
    other = ev.get("swapped_with") or ev.get("best_match_part")
    if "agreement_swapped" in ev:
        return (f"{name} is the wrong type: where it should stand the frame shows {other}'s shape (depth agrees on "
                f"{_pct(ev.get('agreement_swapped'))}, {_pct(ev.get('agreement_own'))} for its own)")
    de_other, de_own = _num(ev.get("delta_e_best_match")), _num(ev.get("delta_e_own"))
    colours = (f" (colour ΔE {de_other:.1f} from {other}'s, {de_own:.1f} from its own)"
               if de_other is not None and de_own is not None else "")
    swap = ", the two are swapped" if ev.get("swapped_with") else ""
    return f"{name} is the wrong type: it looks like {other}{colours}{swap}"


def _colour_words(name: str, ev: Mapping[str, Any]) -> str:
    seen, want = ev.get("observed_color_rgb"), ev.get("expected_color_rgb")
    de, tol = _num(ev.get("delta_e_own")), _num(ev.get("color_tolerance_delta_e"))
    rgb = (f": RGB ({', '.join(str(int(c)) for c in seen)}) instead of ({', '.join(str(int(c)) for c in want)})"
           if isinstance(seen, list | tuple) and isinstance(want, list | tuple) else "")
    far = f", ΔE {de:.1f} from its own colour" + (f" (tolerance {tol:.1f})" if tol is not None else "") \
        if de is not None else ""
    return f"{name} has the wrong colour{rgb}{far}"


def _ok_words(name: str, ev: Mapping[str, Any], score: float) -> str:
    if ev.get("local_fit_ok") and "tolerance_mm" in ev:
        return _local_fit_words(name, ev, beyond=False) + ": within"
    valid = _num(ev.get("valid_px"))
    if valid:
        return f"{name} is as the twin: depth agrees on {100 * score:.0f} % of its {int(valid)} visible pixels"
    return f"{name} is as the twin"


def evidence_words(v: Mapping[str, Any]) -> str:
    """The evidence behind one verdict as a sentence (``part_name``, ``verdict``, ``score``, ``evidence``)."""
    name, verdict = str(v.get("part_name", "?")), str(v.get("verdict", "unknown"))
    ev: Mapping[str, Any] = v.get("evidence") or {}
    if verdict == "position":
        return _position_words(name, ev)
    if verdict == "existence":
        return f"{name} is missing: the surface behind it shows on {_pct(ev.get('far_fraction'))} of its place"
    if verdict == "type":
        return _type_words(name, ev)
    if verdict == "color":
        return _colour_words(name, ev)
    if verdict == "deformation":
        vol = _num(ev.get("volume_cm3"))
        return (f"{name} has extra material: {'?' if vol is None else f'{vol:.2f}'} cm³, standing up to "
                f"{_mm(ev.get('height_mm'))} out")
    if verdict == "crack":
        lost = " (too deep and narrow for the sensor to see into)" if ev.get("lost_depth_px") else ""
        return (f"{name} has missing material (a crack): {_mm(ev.get('depth_mm'))} deep, "
                f"{_mm(ev.get('width_mm'))} wide{lost}")
    if verdict == "unknown":
        reason = str(ev.get("reason", "")).strip()
        return f"{name} cannot be judged" + (f": {reason}" if reason and reason != "unknown" else "")
    if verdict == "ok":
        return _ok_words(name, ev, float(v.get("score", 0.0)))
    return f"{name}: {verdict}" + (f" ({ev['reason']})" if ev.get("reason") else "")


def part_rows(verdicts: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Table rows, defects first: part name and type, verdict label and CSS class, score, evidence in words."""
    return [{"part_name": str(v.get("part_name", "?")), "part_type": str(v.get("part_type", "")),
             "verdict": str(v.get("verdict", "unknown")),
             "label": VERDICT_LABELS.get(str(v.get("verdict")), str(v.get("verdict"))),
             "css": verdict_css(str(v.get("verdict", "unknown"))), "score": f"{float(v.get('score', 0.0)):.2f}",
             "words": evidence_words(v), "view": v.get("view")}
            for v in ordered(verdicts)]


def defect_summary(verdicts: Sequence[Mapping[str, Any]]) -> str:
    """``coil_04 misplaced; coil_07 wrong colour`` (defects only, most certain first; ``""`` when none)."""
    return "; ".join(f"{v.get('part_name')} {VERDICT_LABELS.get(str(v.get('verdict')), v.get('verdict'))}"
                     for v in ordered(verdicts) if _is_defect(v))
