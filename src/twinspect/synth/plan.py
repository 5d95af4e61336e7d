"""Scene plans: which defects each scene of a preset shows, over the kinds an assembly can carry.

``small``: one scene per applicable defect kind and size, plus 2 defect-free. ``paper``: the paper's mix — 48
structural scenes (12 per size: blobs of 1 and 4 cm^3, cracks 3 and 10 mm deep), 37 logical scenes (9 existence,
8 position, 8 type, 8 colour, and 4 with two logical defects: 41 logical defects) and 10 defect-free scenes. A
kind that does not apply gives its scenes to the applicable kinds of its group (structural or logical), so the
group totals stay; when a group has no applicable kind at all its scenes are dropped (the note says so).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from twinspect.core.errors import ConfigError
from twinspect.synth.space import LOGICAL_KINDS, STRUCTURAL_SIZES

__all__ = ["PRESETS", "Planner", "scene_specs", "build_plan"]

PRESETS = ("small", "paper")
Spec = list[tuple[str, float | None]]
_LOGICAL_COUNTS = {"existence": 9, "position": 8, "type": 8, "color": 8}
_COMBOS = (("existence", "color"), ("position", "type"), ("existence", "position"), ("color", "type"))


class Planner(Protocol):
    """What :func:`build_plan` needs from a product: its targets, which apply, and the per-defect draws."""

    targets: list[int]

    def eligible(self, category: str, size: float | None) -> list[int]: ...

    def partners(self, part: int) -> list[int]: ...

    def draw(self, category: str, size: float | None, part: int, partner: int | None,
             rng: np.random.Generator) -> dict: ...


def _spread(total: int, options: list, weights: list[int] | None = None) -> list[int]:
    """``total`` split over ``options`` (by ``weights``, largest remainder, ties to the earlier option)."""
    w = np.asarray(weights if weights is not None else [1] * len(options), np.float64)
    share = total * w / w.sum()
    n = np.floor(share).astype(int)
    for k in np.argsort(-(share - n), kind="stable")[: total - int(n.sum())]:
        n[k] += 1
    return [int(x) for x in n]


def scene_specs(preset: str, applies, n_targets: int) -> tuple[list[Spec], list[str]]:
    """The list of scene specs (before shuffling) and notes; ``applies(category, size)`` says what applies."""
    if preset not in PRESETS:
        raise ConfigError(f"preset must be one of {PRESETS}, got {preset!r}")
    structural: list[tuple[str, float | None]] = [(c, s) for c, s in STRUCTURAL_SIZES if applies(c, s)]
    logical = [k for k in LOGICAL_KINDS if applies(k, None)]
    notes: list[str] = []
    if preset == "small":
        specs: list[Spec] = [[(c, s)] for c, s in structural] + [[(k, None)] for k in logical]
        return specs + [[], []], notes
    specs = []
    if structural:
        for (c, s), n in zip(structural, _spread(48, structural), strict=True):
            specs += [[(c, s)]] * n
    else:
        notes.append("no structural defect applies: the 48 structural scenes are left out")
    if not logical:
        notes.append("no logical defect applies: the 37 logical scenes are left out")
        return specs + [[]] * 10, notes
    combos = [c for c in _COMBOS if c[0] in logical and c[1] in logical]
    if n_targets < 2:
        combos = []
    pool = [(a, b) for a in logical for b in logical if a <= b] if n_targets >= 2 else []
    while combos and len(combos) < 4:
        combos.append(combos[len(combos) % len(combos)])
    if not combos and pool:
        combos = [pool[k % len(pool)] for k in range(4)]
    singles = 37 - len(combos)
    for k, n in zip(logical, _spread(singles, logical, [_LOGICAL_COUNTS[k] for k in logical]), strict=True):
        specs += [[(k, None)]] * n
    specs += [[(a, None), (b, None)] for a, b in combos]
    if len(combos) < 4:
        notes.append(f"only {len(combos)} scenes with two logical defects (one target part): "
                     f"{33 + 2 * len(combos) + (4 - len(combos))} logical defects instead of 41")
    return specs + [[]] * 10, notes


def _pick(planner: Planner, category: str, size: float | None, perm: list[int], used: set[int]
          ) -> tuple[int, int | None] | None:
    """The first unused target in ``perm`` that can carry the defect (and, for a type defect, its first unused
    partner in ``perm``); None when there is none."""
    ok = set(planner.eligible(category, size))
    for part in perm:
        if part in used or part not in ok:
            continue
        if category != "type":
            return part, None
        mates = set(planner.partners(part))
        partner = next((p for p in perm if p not in used and p != part and p in mates), None)
        if partner is not None:
            return part, partner
    return None


def build_plan(preset: str, seed: int, planner: Planner, n_scenes: int | None = None) -> tuple[list[dict], list[str]]:
    """Every scene's defects: ``[{"scene_id", "defects": [{"category", "part", ...}]}]`` and notes.

    Deterministic for ``seed``. Per scene the targets are shuffled once and each defect takes the first unused
    target that can carry it (a type defect also takes its partner, the next unused target it can swap with).
    ``n_scenes`` (default: one pass of the preset, 10 or 95 scenes) makes more or fewer: the preset's mix is
    repeated, each further pass drawn from its own seed, so the first pass is the plan without ``n_scenes``.
    """
    from twinspect.core.errors import TwinspectError

    if n_scenes is not None and n_scenes < 1:
        raise TwinspectError(f"n_scenes must be >= 1, got {n_scenes}")
    specs, notes = scene_specs(preset, lambda c, s: bool(planner.eligible(c, s)), len(planner.targets))
    scenes = _plan_pass(preset, specs, planner, np.random.default_rng([seed, 7919]), 0)
    while n_scenes is not None and len(scenes) < n_scenes:
        scenes += _plan_pass(preset, specs, planner, np.random.default_rng([seed, 7919, len(scenes)]), len(scenes))
    return (scenes if n_scenes is None else scenes[:n_scenes]), notes


def _plan_pass(preset: str, specs: list[Spec], planner: Planner, rng: np.random.Generator,
               first_id: int) -> list[dict]:
    """One pass over the preset's scene specs (the paper preset's in a random order), numbered from ``first_id``."""
    if preset == "paper":
        order = rng.permutation(len(specs))
        specs = [specs[i] for i in order]
    scenes = []
    for sid, spec in enumerate(specs, start=first_id):
        perm = [planner.targets[k] for k in rng.permutation(len(planner.targets))]
        used: set[int] = set()
        defects = []
        for cat, size in spec:
            picked = _pick(planner, cat, size, perm, used)
            if picked is None:  # a second defect with no part left for it: the scene shows one
                continue
            part, partner = picked
            used.update(p for p in (part, partner) if p is not None)
            defects.append(planner.draw(cat, size, part, partner, rng))
        scenes.append({"scene_id": sid, "defects": defects})
    return scenes
