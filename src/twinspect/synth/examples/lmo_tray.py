"""Example assembly: a kit of the eight LM-O objects, each lying in its own pocket of a moulded tray.

The objects are the LM-O CAD models (``obj_0000NN.ply``, mm, vertex colours) read from ``--lmo DIR``; they are
referenced by path from the written ``assembly.json`` and never copied. Each object lies in its most probable
stable pose (trimesh), its flat colour is the median of its vertex colours, and the tray gets one pocket per object
(its footprint plus 5 mm on every side, 20 mm deep), packed in two rows, largest first.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, cast

import numpy as np

from twinspect.core.errors import ModelError

__all__ = ["LMO_OBJECTS", "write_lmo_tray", "find_lmo_models"]

LMO_OBJECTS = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher"}
FLOOR_MM = 8.0
POCKET_DEPTH_MM = 20.0
WALL_MM = 10.0
CLEARANCE_MM = 5.0
GAP_MM = 0.2  # between an object and the pocket floor
TRAY_COLOR = (52, 62, 80)


def find_lmo_models(lmo: str | os.PathLike[str]) -> dict[int, Path]:
    """The eight model files under ``lmo`` (or ``lmo/models``); a clear error naming what is missing."""
    root = Path(lmo)
    folder = root / "models" if (root / "models").is_dir() else root
    files = {k: folder / f"obj_{k:06d}.ply" for k in LMO_OBJECTS}
    missing = [f.name for f in files.values() if not f.is_file()]
    if missing:
        raise ModelError(f"LM-O models not found in {folder.resolve()}: expected "
                         f"{', '.join(f.name for f in files.values())}, missing {', '.join(missing)} "
                         "(pass --lmo DIR, the folder of the LM-O BOP models, e.g. ../shared/data/lmo)")
    return files


def _resting(path: Path) -> tuple[np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Rotation of the most probable stable pose, the rotated (min, max) corners and the median colour."""
    import trimesh

    mesh = cast(trimesh.Trimesh, trimesh.load(str(path), process=False))
    poses, _ = trimesh.poses.compute_stable_poses(mesh)
    R = np.asarray(poses[0])[:3, :3]
    v = np.asarray(mesh.vertices) @ R.T
    visual: Any = mesh.visual  # vertex colours (LM-O models carry them)
    color = cast("tuple[int, int, int]", tuple(int(c) for c in np.median(np.asarray(visual.vertex_colors)[:, :3],
                                                                        axis=0)))
    return R, np.stack([v.min(axis=0), v.max(axis=0)]), color


def _pack(sizes: dict[int, np.ndarray]) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """Pocket centres (x, y) in two rows, largest footprint first, and the tray's outer size (x, y)."""
    order = sorted(sizes, key=lambda k: -float(np.prod(sizes[k])))
    rows: list[list[int]] = [[], []]
    widths = [0.0, 0.0]
    for k in order:  # fill the shorter row
        r = int(np.argmin(widths))
        rows[r].append(k)
        widths[r] += sizes[k][0] + WALL_MM
    depth = [max(sizes[k][1] for k in row) for row in rows]
    width = max(widths) + WALL_MM
    centres = {}
    y = -(sum(depth) + 3 * WALL_MM) / 2 + WALL_MM
    for row, d in zip(rows, depth, strict=True):
        x = -width / 2 + WALL_MM
        for k in row:
            centres[k] = np.array([x + sizes[k][0] / 2, y + d / 2])
            x += sizes[k][0] + WALL_MM
        y += d + WALL_MM
    return centres, np.array([width, sum(depth) + 3 * WALL_MM])


def _tray_mesh(centres: dict[int, np.ndarray], sizes: dict[int, np.ndarray], outer: np.ndarray):
    from manifold3d import Manifold

    height = FLOOR_MM + POCKET_DEPTH_MM
    tray = Manifold.cube([float(outer[0]), float(outer[1]), height], center=True).translate([0, 0, height / 2])
    for k, c in centres.items():
        pocket = Manifold.cube([float(sizes[k][0]), float(sizes[k][1]), POCKET_DEPTH_MM + 1.0], center=True)
        tray = tray - pocket.translate([float(c[0]), float(c[1]), FLOOR_MM + (POCKET_DEPTH_MM + 1.0) / 2])
    return tray


def write_lmo_tray(out: str | os.PathLike[str], lmo: str | os.PathLike[str]) -> Path:
    """Write ``out/assembly.json`` and ``out/meshes/tray.ply``; the LM-O meshes are referenced by path."""
    import trimesh

    from twinspect.cad.assembly import AssemblySpec
    from twinspect.io.atomic import atomic_write_bytes
    from twinspect.synth.parts import manifold_arrays

    out = Path(out)
    files = find_lmo_models(lmo)
    rest = {k: _resting(p) for k, p in files.items()}
    sizes = {k: (r[1][1] - r[1][0])[:2] + 2 * CLEARANCE_MM for k, r in rest.items()}
    centres, outer = _pack(sizes)
    v, f = manifold_arrays(_tray_mesh(centres, sizes, outer))
    data = cast(bytes, trimesh.Trimesh(v, f, process=False).export(file_type="ply", encoding="binary"))
    atomic_write_bytes(out / "meshes" / "tray.ply", data)
    parts: list[dict[str, Any]] = [{"name": "tray", "type": "tray", "color": list(TRAY_COLOR),
                                    "mesh": "meshes/tray.ply"}]
    for k, name in LMO_OBJECTS.items():
        R, box, color = rest[k]
        lo, hi = box
        t = [float(centres[k][0] - (lo[0] + hi[0]) / 2), float(centres[k][1] - (lo[1] + hi[1]) / 2),
             float(FLOOR_MM + GAP_MM - lo[2])]
        rel = os.path.relpath(files[k].resolve(), out.resolve())
        parts.append({"name": name, "type": name, "color": list(color), "mesh": rel,
                      "pose": {"R": R.reshape(-1).tolist(), "t_mm": t},
                      "tolerance": {"position_mm": 2.0, "rotation_deg": 5.0}})
    spec = AssemblySpec.model_validate({"name": "lmo_tray", "mesh_unit": "mm", "symmetry_order": 1,
                                        "parts": parts})
    return spec.to_file(out / "assembly.json")
