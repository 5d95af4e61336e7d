"""Example assemblies for ``twinspect example NAME --out DIR``: the motor, a tray of the LM-O objects, a shaft line.

Each writes an ``assembly.json`` (and the meshes it needs) that ``twinspect synth --model`` and ``twinspect
inspect --model`` take as they are.
"""

from __future__ import annotations

import os
from pathlib import Path

from twinspect.core.errors import UsageError

__all__ = ["EXAMPLES", "write_example", "DEFAULT_LMO"]

EXAMPLES = ("motor", "lmo-tray", "mechanical")
DEFAULT_LMO = Path("../shared/data/lmo")


def write_example(name: str, out: str | os.PathLike[str], lmo: str | os.PathLike[str] | None = None) -> Path:
    """Write example ``name`` (one of :data:`EXAMPLES`) into ``out``; return its ``assembly.json``.

    ``lmo``: the LM-O folder (``models/obj_0000NN.ply``) for ``lmo-tray`` (default ``../shared/data/lmo``).
    """
    out = Path(out)
    if name == "motor":
        from twinspect.synth.motor import write_motor_assembly

        return write_motor_assembly(out)
    if name == "lmo-tray":
        from twinspect.synth.examples.lmo_tray import write_lmo_tray

        return write_lmo_tray(out, DEFAULT_LMO if lmo is None else lmo)
    if name == "mechanical":
        from twinspect.synth.examples.mechanical import write_mechanical

        return write_mechanical(out)
    raise UsageError(f"example must be one of {', '.join(EXAMPLES)}, got {name!r}")
