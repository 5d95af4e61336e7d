"""Which defects an assembly can carry, derived from its geometry (the *defect space*).

* the base (the part the others stand on: it touches the table and covers at least half the footprint) is the
  reference and carries no defect; every other part the camera can see from above is a *target*;
* existence and position need two parts or more (a lone part has nothing to be missing or misplaced from); a
  move is 3-15 mm and a turn 5-30 deg, both starting at twice the part's tolerance (a part within its tolerance
  is ok), and a turn is only used for a part whose turn shows (not a cylinder about its axis);
* type needs two targets of different types that a fitter could mistake for each other (every extent within a
  factor 2) and that look different: identical geometry with colours at least dE 25 apart exchange type and
  colour; different geometry trades places when each fits the other's place (interference with the rest at most
  0.5 % of its volume, lifted onto what is there when too big), else one is replaced by the other's mesh if that
  fits;
* deformation of v cm^3 needs a visible face flat enough for the blob's footprint; a crack of depth d needs a
  visible face where a groove of 10-24 mm lies on the part and the part is at least d + 1.5 mm thick under it;
  both need a watertight mesh (booleans).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from twinspect.synth.defects import BLOB_RADIUS_FACTOR, blob_tolerance_mm, fit_mm3, placement_into
from twinspect.synth.surface import PartRays, fits, symmetry_error_mm, visible_samples

if TYPE_CHECKING:
    from twinspect.synth.parts import SynthPart

__all__ = ["DefectSpace", "analyse", "STRUCTURAL_SIZES", "LOGICAL_KINDS", "MIN_DELTA_E", "kind_key", "lab"]

STRUCTURAL_SIZES = (("deformation", 1.0), ("deformation", 4.0), ("crack", 3.0), ("crack", 10.0))
LOGICAL_KINDS = ("existence", "position", "type", "color")
MIN_DELTA_E = 25.0
CRACK_LENGTHS_MM = (24.0, 16.0, 10.0)
MIN_ANCHORS = 3
SIZE_RATIO = 2.0
MOVE_MM = (3.0, 15.0)
TURN_DEG = (5.0, 30.0)


def kind_key(category: str, size: float | None) -> str:
    return category if size is None else f"{category}:{size:g}"


def lab(rgb: np.ndarray) -> np.ndarray:
    """CIELAB of sRGB colours (n, 3) 0-255."""
    from twinspect.compare.deviation import rgb_to_lab

    return np.asarray(rgb_to_lab(np.asarray(rgb, np.uint8).reshape(-1, 1, 3)), np.float64).reshape(-1, 3)


@dataclass
class DefectSpace:
    """What each part can carry; ``eligible[kind_key]`` lists part indices in assembly order."""

    base: int | None
    targets: list[int]
    up: np.ndarray
    eligible: dict[str, list[int]] = field(default_factory=dict)
    turnable: set[int] = field(default_factory=set)
    move_mm: dict[int, tuple[float, float]] = field(default_factory=dict)  # translation range per part
    turn_deg: dict[int, tuple[float, float]] = field(default_factory=dict)  # turn range of turnable parts
    pairs: dict[int, dict[int, str]] = field(default_factory=dict)  # i -> {j: exchange | trade | replace}
    placements: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)  # (src, dst) -> 4x4
    placement_fits: dict[tuple[int, int], bool] = field(default_factory=dict)
    palettes: dict[int, list[tuple[int, int, int]]] = field(default_factory=dict)
    anchors: dict[str, dict[int, tuple[np.ndarray, np.ndarray]]] = field(default_factory=dict)
    crack_length_mm: dict[str, dict[int, float]] = field(default_factory=dict)
    reasons: dict[str, str] = field(default_factory=dict)

    def applies(self, key: str) -> bool:
        return bool(self.eligible.get(key))

    def summary(self, names: list[str]) -> dict:
        """JSON-ready: per kind whether it applies, on which parts, and why not."""
        out = {}
        for cat, size in (*STRUCTURAL_SIZES, *((k, None) for k in LOGICAL_KINDS)):
            key = kind_key(cat, size)
            parts = self.eligible.get(key, [])
            entry: dict = {"applies": bool(parts), "parts": [names[i] for i in parts]}
            if key in self.reasons:
                entry["reason"] = self.reasons[key]
            out[key] = entry
        return out


def find_base(parts: list[SynthPart], up: np.ndarray) -> int | None:
    """The part that touches the table and covers at least half of the assembly's footprint, if any."""
    from scipy.spatial import ConvexHull, QhullError

    present = [i for i, p in enumerate(parts) if p.present]
    if len(present) < 2:
        return None
    from twinspect.synth.surface import tangent_basis

    e1, e2 = tangent_basis(up)
    basis = np.stack([e1[0], e2[0]])
    heights = {i: np.asarray(parts[i].vertices) @ up for i in present}
    floor = min(float(h.min()) for h in heights.values())

    def area(points: np.ndarray) -> float:
        try:
            return float(ConvexHull(points @ basis.T).volume)
        except (QhullError, ValueError):
            return 0.0

    total = area(np.concatenate([np.asarray(parts[i].vertices) for i in present]))
    best = max(present, key=lambda i: area(np.asarray(parts[i].vertices)))
    if heights[best].min() - floor <= 1.0 and area(np.asarray(parts[best].vertices)) >= 0.5 * total:
        return best
    return None


def _structural(space: DefectSpace, parts: list[SynthPart], rays: PartRays, samples: dict) -> None:
    for cat, size in STRUCTURAL_SIZES:
        key = kind_key(cat, size)
        space.anchors[key], space.crack_length_mm[key] = {}, {}
        for i in space.targets:
            if parts[i].solid is None or not len(samples[i][0]):
                continue
            pts, nrm = samples[i]
            if cat == "deformation":
                side = (size * 1000.0) ** (1 / 3)
                tol = blob_tolerance_mm(size)
                ok = fits(rays, i, pts, nrm, BLOB_RADIUS_FACTOR * side, tol, thickness_mm=tol + 1.0)
                if ok.sum() >= MIN_ANCHORS:
                    space.anchors[key][i] = (pts[ok], nrm[ok])
                continue
            for length in CRACK_LENGTHS_MM:
                ok = fits(rays, i, pts, nrm, length / 2, max(1.0, 0.1 * length), thickness_mm=size + 1.5)
                if ok.sum() >= MIN_ANCHORS:
                    space.anchors[key][i] = (pts[ok], nrm[ok])
                    space.crack_length_mm[key][i] = length
                    break
        space.eligible[key] = sorted(space.anchors[key])
        if not space.eligible[key]:
            watertight = [i for i in space.targets if parts[i].solid is not None]
            space.reasons[key] = ("no target part has a watertight mesh (booleans need one)" if not watertight else
                                  f"no visible face of a watertight target part is large/flat/thick enough for "
                                  f"{'a blob of' if cat == 'deformation' else 'a crack'} {size:g} "
                                  f"{'cm^3' if cat == 'deformation' else 'mm deep'}")


def _turn_shows(part: SynthPart, up: np.ndarray) -> bool:
    v = np.asarray(part.vertices)
    centre = (v.min(axis=0) + v.max(axis=0)) / 2
    size = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    err = min(symmetry_error_mm(v, np.asarray(part.faces), centre, up, a) for a in (5.0, 12.0, 30.0))
    return err > max(0.5, 0.01 * size)


def _position(space: DefectSpace, parts: list[SynthPart], candidates: list[int]) -> None:
    """Moves of 3-15 mm and turns of 5-30 deg, starting at twice the part's tolerance (a smaller move is ok)."""
    for i in candidates:
        tol = parts[i].tolerance or (0.0, 0.0)
        lo_mm, lo_deg = max(MOVE_MM[0], 2 * tol[0]), max(TURN_DEG[0], 2 * tol[1])
        if lo_mm <= MOVE_MM[1]:
            space.move_mm[i] = (lo_mm, MOVE_MM[1])
        if lo_deg <= TURN_DEG[1] and _turn_shows(parts[i], space.up):
            space.turn_deg[i] = (lo_deg, TURN_DEG[1])
    space.turnable = set(space.turn_deg)
    space.eligible["position"] = sorted(set(space.move_mm) | space.turnable)
    if not space.eligible["position"]:
        space.reasons["position"] = ("a single part: nothing to be misplaced relative to" if not candidates else
                                     "every part's tolerance is wider than a 15 mm move and a 30 deg turn")


def _comparable(a: SynthPart, b: SynthPart) -> bool:
    """Whether a fitter could take one part for the other: every (sorted) extent within a factor 2."""
    from twinspect.core.geometry import comparable_extents

    return comparable_extents(np.ptp(np.asarray(a.vertices), axis=0), np.ptp(np.asarray(b.vertices), axis=0),
                              SIZE_RATIO)


def _type_pairs(space: DefectSpace, parts: list[SynthPart]) -> None:
    labs = {i: lab(np.array([parts[i].color]))[0] for i in space.targets}
    for i in space.targets:
        for j in space.targets:
            if i == j or parts[i].type == parts[j].type or not _comparable(parts[i], parts[j]):
                continue
            if parts[i].geometry_key == parts[j].geometry_key:
                if float(np.linalg.norm(labs[i] - labs[j])) >= MIN_DELTA_E:
                    space.pairs.setdefault(i, {})[j] = "exchange"
                continue
            fit = {}
            for src, dst in ((j, i), (i, j)):
                if (src, dst) not in space.placements:
                    rest = [p for k, p in enumerate(parts) if k not in (src, dst) and p.present]
                    T, extra = placement_into(parts[src], parts[dst], space.up, rest)
                    space.placements[(src, dst)] = T
                    solid = parts[src].solid
                    vol = solid.volume() if solid is not None else 0.0
                    space.placement_fits[(src, dst)] = extra <= fit_mm3(vol)
                fit[(src, dst)] = space.placement_fits[(src, dst)]
            if fit[(j, i)] and fit[(i, j)]:
                space.pairs.setdefault(i, {})[j] = "trade"
            elif fit[(j, i)]:
                space.pairs.setdefault(i, {})[j] = "replace"
    space.eligible["type"] = sorted(space.pairs)
    if not space.eligible["type"]:
        space.reasons["type"] = ("fewer than two target parts of different types" if len({parts[i].type for i in
                                 space.targets}) < 2 else "no two parts of different types look different or fit "
                                 "each other's place")


def _palette(space: DefectSpace, parts: list[SynthPart]) -> None:
    grid = np.array([(r, g, b) for r in range(0, 256, 51) for g in range(0, 256, 51) for b in range(0, 256, 51)])
    gl = lab(grid)
    own = lab(np.array([p.color for p in parts]))
    far_all = np.min(np.linalg.norm(gl[:, None] - own[None], axis=2), axis=1) >= MIN_DELTA_E
    for i in space.targets:
        far_own = np.linalg.norm(gl - own[i], axis=1) >= MIN_DELTA_E
        cand = grid[far_all] if far_all.any() else grid[far_own]
        space.palettes[i] = [tuple(int(x) for x in c) for c in cand]  # type: ignore[misc]


def analyse(parts: list[SynthPart], up: np.ndarray, min_visible: int = 20) -> DefectSpace:
    """The defect space of the nominal ``parts`` (assembly frame) for a table normal ``up``."""
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    rays = PartRays(parts)
    base = find_base(parts, up)
    samples = {i: visible_samples(p, i, up, rays) if p.present else (np.zeros((0, 3)), np.zeros((0, 3)))
               for i, p in enumerate(parts)}
    present = [i for i, p in enumerate(parts) if p.present]
    targets = [i for i in present if i != base and len(samples[i][0]) >= min_visible]
    if len(present) == 1:
        targets = present
    space = DefectSpace(base, targets, up)
    hidden = [parts[i].name for i in present if i != base and i not in targets]
    if hidden:
        space.reasons["hidden"] = f"parts not seen from above, carry no defect: {hidden}"
    _structural(space, parts, rays, samples)
    many = len(present) >= 2
    for k in ("existence", "color"):
        space.eligible[k] = list(targets) if (many or k == "color") else []
        if not space.eligible[k]:
            space.reasons[k] = "a single part: nothing to be missing relative to"
    _position(space, parts, targets if many else [])
    _type_pairs(space, parts)
    _palette(space, parts)
    if not space.palettes or not any(space.palettes.values()):
        space.eligible["color"] = []
        space.reasons["color"] = "no colour at least dE 25 away from the parts' colours"
    return space
