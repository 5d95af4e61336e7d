"""What ``dataset_info.json`` says about the product: its parts, layout, the defect kinds that apply, and notes.

Added fields (beside the format, generator, seed, preset, scene counts, model and obj_id of every dataset):
``assembly`` (name, source, parts with index / name / type / watertight, base part, defect targets),
``defect_model`` (``"derived"`` or the built-in motor's ``"axial_flux_motor"``), ``defect_kinds`` (per kind and
size: applies, on which parts, why not), ``layout`` (resting pose, scale, camera distances, table),
``symmetry`` (declared order and whether the geometry has it), ``overlaps``, ``small_parts``,
``scene_info_keys`` (the keys of ``scene_info.json`` defects) and ``notes`` (every warning in words).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from twinspect.synth.checks import overlap_notes, small_part_notes, symmetry_check
from twinspect.synth.layout import Layout, derive_layout
from twinspect.synth.product import AssemblyProduct, MotorProduct
from twinspect.synth.space import LOGICAL_KINDS, STRUCTURAL_SIZES, kind_key

if TYPE_CHECKING:
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.synth.dataset import SynthConfig

__all__ = ["describe", "SCENE_INFO_KEYS"]

SCENE_INFO_KEYS = {
    "part": "index of the defective part in assembly.json (0-based)",
    "part_name": "its name (assembly path only)",
    "swapped_with_part": "type defects: index of the other part (trade / exchange) or of the part whose mesh "
                         "replaced it (replace)",
    "mode": "type defects: exchange (same geometry, type and colour exchanged), trade (both moved), replace "
            "(only 'part' is wrong)",
    "coil": "motor only: part - 1 (kept for older readers)",
    "swapped_with": "motor only: swapped_with_part - 1",
}


def _motor_kinds(product: MotorProduct) -> dict:
    names = [f"coil_{i - 1:02d}" for i in product.targets]
    return {kind_key(c, s): {"applies": True, "parts": names}
            for c, s in (*STRUCTURAL_SIZES, *((k, None) for k in LOGICAL_KINDS))}


def describe(product: MotorProduct | AssemblyProduct, cfg: SynthConfig, intr: CameraIntrinsics
             ) -> tuple[Layout, dict]:
    """The scene layout of ``product`` for ``cfg`` and the fields it adds to ``dataset_info.json``."""
    parts = product.nominal()
    layout = derive_layout(parts, cfg.sensor, intr, cfg.distance_mm)
    if isinstance(product, MotorProduct):
        declared, kinds, model = product.p.n_coils, _motor_kinds(product), "axial_flux_motor"
    else:
        declared, kinds, model = product.loaded.spec.symmetry_order, product.space.summary(
            [p.name for p in parts]), "derived"
    symmetry = symmetry_check(parts, declared)
    overlaps = overlap_notes(parts)
    small = small_part_notes(parts, layout, intr)
    notes = list(product.notes)
    notes += [o["note"] for o in overlaps]
    if "note" in symmetry:
        notes.append(symmetry["note"])
    notes += [s["note"] for s in small]
    if isinstance(product, AssemblyProduct):
        notes += [f"{k}: {v}" for k, v in product.space.reasons.items() if k == "hidden"]
        notes += [f"{k} does not apply: {v['reason']}" for k, v in kinds.items() if not v["applies"]]
    assembly = {"name": product.name, "source": product.source, "base_part": product.base,
                "targets": list(product.targets),
                "parts": [{"index": i, "name": p.name, "type": p.type, "watertight": p.solid is not None
                           or not p.present} for i, p in enumerate(parts)]}
    return layout, {"assembly": assembly, "defect_model": model, "defect_kinds": kinds,
                    "layout": layout.to_json(), "symmetry": symmetry, "overlaps": overlaps, "small_parts": small,
                    "scene_info_keys": SCENE_INFO_KEYS, "notes": notes}
