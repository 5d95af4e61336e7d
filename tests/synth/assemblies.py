"""Tiny assembly files for the generator's tests (primitives and hand-made meshes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def box_part(name, size, t, color=(200, 60, 40), type_=None, **extra):
    return {"name": name, "type": type_ or name, "color": list(color),
            "primitive": {"kind": "box", "size_mm": list(size)},
            "pose": {"R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_mm": list(t)}, **extra}


def write_assembly(folder: Path, parts: list[dict], name="test_assembly", **top) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "assembly.json"
    path.write_text(json.dumps({"name": name, "mesh_unit": "mm", "parts": parts, **top}))
    return path


def plate_with_blocks(folder: Path, **top) -> Path:
    """A 200 x 140 x 10 plate carrying four blocks of two types (two sizes, four colours)."""
    parts = [box_part("plate", (200, 140, 10), (0, 0, 5), (90, 95, 100))]
    for k, (x, y) in enumerate([(-50, -35), (50, -35), (-50, 35), (50, 35)]):
        size = (40, 30, 30) if k % 2 == 0 else (30, 30, 24)
        colors = [(200, 40, 40), (40, 160, 60), (40, 90, 200), (220, 200, 40)]
        parts.append(box_part(f"block_{k}", size, (x, y, 10 + size[2] / 2), colors[k], type_=f"block_{k % 2}"))
    return write_assembly(folder, parts, **top)


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    import trimesh

    path.parent.mkdir(parents=True, exist_ok=True)
    if len(faces):
        data = trimesh.Trimesh(vertices, faces, process=False).export(file_type="ply", encoding="ascii")
        path.write_bytes(data if isinstance(data, bytes) else data.encode())
        return path
    lines = ["ply", "format ascii 1.0", f"element vertex {len(vertices)}", "property float x", "property float y",
             "property float z", "element face 0", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{c:.4f}" for c in v) for v in vertices]
    path.write_text("\n".join(lines) + "\n")
    return path
