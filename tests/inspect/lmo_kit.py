"""The LM-O kit for the real-frame tests: several LM-O objects written as one assembly at their ground-truth
poses (camera frame = assembly frame), and the expectation changes whose ground-truth masks the tests compute
independently of the pipeline (Open3D ray casting of the assemblies, not the inspection's renders)."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np

from tests.conftest import LMO

NAMES = {1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue", 12: "holepuncher"}
KIT = (5, 6, 8, 9, 12)  # over 90 % visible
CAN_TOP = {"name": "can open top", "part": "can", "min_mm": [-40, -71, 8], "max_mm": [41, 77, 28]}


def frame_and_poses():
    from twinspect.io import load_bop_frame

    frame, gts, _ = load_bop_frame(LMO / "test" / "000002", 3, LMO / "camera.json")
    return frame, {g.obj_id: g.pose for g in gts}


def kit_spec(poses: dict, tolerance_mm: float = 10.0, objs=KIT) -> dict:
    from twinspect.cad import load_mesh

    parts = []
    for o in objs:
        path = LMO / "models" / f"obj_{o:06d}.ply"
        col = [int(c) for c in np.median(load_mesh(path, unit="mm").vertex_colors, axis=0)]
        P = poses[o]
        parts.append({"name": NAMES[o], "type": NAMES[o], "color": col, "mesh": str(path), "keep_mesh_colors": True,
                      "pose": {"R": P.R.reshape(-1).tolist(), "t_mm": P.t_mm.tolist()}})
    return {"name": "lmo_kit", "mesh_unit": "mm", "tolerance": {"position_mm": tolerance_mm, "rotation_deg": 10.0},
            "parts": parts, "ignore_regions": [CAN_TOP]}


def part(spec: dict, name: str) -> dict:
    return next(p for p in spec["parts"] if p["name"] == name)


def write(spec: dict, path: Path) -> Path:
    path.write_text(json.dumps(spec))
    return path


def inspect_kit(spec: dict, tmp_path: Path, frame):
    from twinspect.cad import load_model
    from twinspect.core import Pose
    from twinspect.inspect import Inspector

    model = load_model(write(spec, tmp_path / f"kit_{len(list(tmp_path.iterdir()))}.json"))
    with Inspector(model) as ins:
        res = ins.inspect(frame, initial_pose=Pose.identity())
    return res, {v.part_name: v for v in res.verdicts}


def visible(spec: dict, name: str, tmp_path: Path, frame):
    """(mask of the named part where it is the first surface, depth) of the assembly, by Open3D ray casting."""
    from twinspect.cad import load_model
    from twinspect.core import Pose
    from twinspect.render import create_renderer

    model = load_model(write(spec, tmp_path / "gt.json"))
    with create_renderer(model, "open3d") as r:
        ren = r.render(Pose.identity(), frame.intrinsics)
    return ren.part_id == model.part_index(name), ren.depth_mm


def board_axes(frame):
    """Two unit vectors along the board (the frame's dominant plane)."""
    from twinspect.core.geometry import backproject_pixels, fit_plane

    d = frame.depth_mm
    vs, us = np.nonzero(d > 0)
    plane = fit_plane(backproject_pixels(d, frame.intrinsics, vs, us), 6.0, 500, 20000, 0.2)
    a = np.cross(plane.normal, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    return plane, a, np.cross(plane.normal, a)


def shifted(spec_part: dict, v) -> dict:
    out = copy.deepcopy(spec_part)
    out["pose"]["t_mm"] = (np.asarray(out["pose"]["t_mm"]) + np.asarray(v)).tolist()
    return out


def free_spot_copy(spec: dict, name: str, frame, tmp_path: Path) -> dict:
    """A copy of part ``name`` moved along the board to where its pixels see the bare board (no object)."""
    from twinspect.core.geometry import backproject_pixels

    plane, a, b = board_axes(frame)
    best = None
    for du, dv in sorted(((u, v) for u in np.linspace(-240, 240, 9) for v in np.linspace(-240, 240, 9)),
                         key=lambda uv: uv[0] ** 2 + uv[1] ** 2):
        extra = shifted(part(spec, name), du * a + dv * b)
        extra["name"] = f"{name}_extra"
        s = copy.deepcopy(spec)
        s["parts"].append(extra)
        m, _ = visible(s, extra["name"], tmp_path, frame)
        if m.sum() < 500:
            continue
        h = plane.signed_distance(backproject_pixels(frame.depth_mm, frame.intrinsics,
                                                     *np.nonzero(m & (frame.depth_mm > 0))))
        free = float(np.mean(np.abs(h) < 8.0))
        if best is None or free > best[0]:
            best = (free, s)
        if free > 0.99:
            break
    assert best is not None and best[0] > 0.95
    return best[1]


def mesh_edit(kind: str, size: float, spec: dict, name: str, obj: int, tmp_path: Path, frame) -> dict:
    """``spec`` with part ``name``'s mesh edited (manifold3d booleans at a camera-facing surface point near its
    visible centre): ``"blob"`` subtracts a sphere of ``size`` cm3 (the real part then shows extra material),
    ``"ridge:W"`` adds a ridge W mm wide and ``size`` mm high (the real part lacks it)."""
    import trimesh
    from manifold3d import Manifold, Mesh

    m_vis, depth = visible(spec, name, tmp_path, frame)
    ys, xs = np.nonzero(m_vis)
    k = int(np.argmin((ys - ys.mean()) ** 2 + (xs - xs.mean()) ** 2))
    K, z = frame.intrinsics, float(depth[ys[k], xs[k]])
    pc = np.array([(xs[k] - K.cx) * z / K.fx, (ys[k] - K.cy) * z / K.fy, z])
    p = part(spec, name)
    R, t = np.reshape(p["pose"]["R"], (3, 3)), np.asarray(p["pose"]["t_mm"])
    mesh = trimesh.load(str(LMO / "models" / f"obj_{obj:06d}.ply"), process=False)
    cen = mesh.triangles_center
    tri = int(np.argmin(np.linalg.norm(cen - R.T @ (pc - t), axis=1)))
    n = mesh.face_normals[tri]
    c = R.T @ (pc - t)
    solid = Manifold(Mesh(vert_properties=np.asarray(mesh.vertices, np.float32),
                          tri_verts=np.asarray(mesh.faces, np.uint32)))
    if kind == "blob":
        lo, hi = 1.0, 40.0
        for _ in range(40):  # a sphere half sunk below the surface, sized to remove exactly `size` cm3
            r = 0.5 * (lo + hi)
            cut = solid - Manifold.sphere(r, 64).translate((c - n * 0.5 * r).tolist())
            lo, hi = (lo, r) if solid.volume() - cut.volume() > size * 1000 else (r, hi)
        out = cut
    else:
        width = float(kind.split(":")[1])
        t1 = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        t1 /= np.linalg.norm(t1)
        T = np.eye(4)
        T[:3, :3] = np.stack([t1, np.cross(n, t1), n], axis=1)
        T[:3, 3] = c + n * (size / 2 - 2.0)
        out = solid + Manifold.cube([30.0, width, size + 4.0], center=True).transform(T[:3, :].tolist())
    mm = out.to_mesh()
    path = tmp_path / f"edit_{kind.replace(':', '_')}_{size:g}.ply"
    trimesh.Trimesh(np.asarray(mm.vert_properties)[:, :3], np.asarray(mm.tri_verts), process=False).export(path)
    s = copy.deepcopy(spec)
    part(s, name).update(mesh=str(path), keep_mesh_colors=False)
    return s
