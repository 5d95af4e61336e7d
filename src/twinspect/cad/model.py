"""The digital twin's geometry: one triangle mesh in mm that remembers which triangle belongs to which part."""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING, cast

import numpy as np

from twinspect.core.errors import ModelError

if TYPE_CHECKING:
    from collections.abc import Iterable, Mapping, Sequence

    import trimesh

    from twinspect.cad.symmetry import Spin

__all__ = ["IgnoreBox", "Part", "Tolerance", "TwinModel", "UNIT_TO_MM"]

UNIT_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "inch": 25.4}
_SPIN_SAMPLES = 4000  # surface samples per part for its symmetry


def _xyz(values: Sequence[float]) -> tuple[float, float, float]:
    """``tuple(values)``, typed as 3 values (:class:`IgnoreBox` checks the count)."""
    return cast("tuple[float, float, float]", tuple(values))


@dataclass(frozen=True)
class Tolerance:
    """How far a part may sit from its CAD place and still be ``ok`` (a local best-fit measures it).

    Parameters
    ----------
    position_mm : float
        Largest displacement of the part (its visible centroid), mm (> 0).
    rotation_deg : float
        Largest rotation of the part, degrees (> 0).
    """

    position_mm: float = 2.0
    rotation_deg: float = 5.0

    def __post_init__(self) -> None:
        for name in ("position_mm", "rotation_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
                raise ModelError(f"tolerance {name} must be a number > 0, got {v!r}")


@dataclass(frozen=True)
class Part:
    """One part of an assembly.

    Parameters
    ----------
    index : int
        Part id, as written in the renderer's ``part_id`` map (0-based).
    name : str
        Unique name, e.g. ``"coil_07"``.
    type : str
        Type label; two parts of one type are interchangeable.
    color_rgb : tuple of 3 int
        Nominal albedo (0-255).
    tolerance : Tolerance or None
        How far it may sit from its CAD place; None = not declared (no local best-fit for this part).
    frame : (4, 4) nested tuple or None
        The part's own frame in the model frame (its pose in the assembly file); None = the model frame. Lets
        another part's geometry be put in its place (a swapped part).
    color_known : bool
        Whether ``color_rgb`` is the part's colour (declared, or read from its mesh); False for a mesh file that
        carries no colour (an STL from CAD): it is rendered grey, and its colour is not judged.
    """

    index: int
    name: str
    type: str
    color_rgb: tuple[int, int, int]
    tolerance: Tolerance | None = None
    frame: tuple[tuple[float, ...], ...] | None = None
    color_known: bool = True

    @property
    def frame_matrix(self) -> np.ndarray:
        """(4, 4) float64 part-to-model transform (identity when the part has no frame of its own)."""
        return np.eye(4) if self.frame is None else np.asarray(self.frame, np.float64)


@dataclass(frozen=True)
class IgnoreBox:
    """A don't-care region of the twin: an axis-aligned box in the model frame, mm.

    Pixels whose twin surface (at the estimated pose) lies inside it are not judged: where the CAD knowingly
    differs from the real part (an opening the scan closed, a label, a flexible cable).

    Parameters
    ----------
    min_mm, max_mm : tuple of 3 float
        Opposite corners, mm (``min_mm < max_mm`` on every axis), in the box's own frame.
    name : str
        Why it is ignored (shown in reports).
    frame_to_model : (4, 4) nested tuple or None
        The box's frame in the model frame (for a box declared in one part's own frame); None = the model frame.
    """

    min_mm: tuple[float, float, float]
    max_mm: tuple[float, float, float]
    name: str = ""
    frame_to_model: tuple[tuple[float, ...], ...] | None = None

    def __post_init__(self) -> None:
        lo, hi = np.asarray(self.min_mm, np.float64), np.asarray(self.max_mm, np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ModelError(f"ignore box {self.name!r}: min_mm and max_mm must be 3 finite numbers each, got "
                             f"{self.min_mm} and {self.max_mm}")
        if not np.all(lo < hi):
            raise ModelError(f"ignore box {self.name!r}: min_mm {tuple(lo)} must be below max_mm {tuple(hi)} on "
                             "every axis")
        object.__setattr__(self, "min_mm", tuple(float(x) for x in lo))
        object.__setattr__(self, "max_mm", tuple(float(x) for x in hi))

    def contains(self, points_mm: np.ndarray) -> np.ndarray:
        """(n,) bool: which of the (n, 3) model-frame points (mm) lie inside the box."""
        p = np.asarray(points_mm, np.float64)
        if self.frame_to_model is not None:
            T = np.asarray(self.frame_to_model, np.float64)
            p = (p - T[:3, 3]) @ T[:3, :3]  # model frame -> box frame: R^T (p - t)
        inside: np.ndarray = np.all((p >= np.asarray(self.min_mm)) & (p <= np.asarray(self.max_mm)), axis=-1)
        return inside


@dataclass(frozen=True, eq=False)
class TwinModel:
    """A CAD model ready for rendering: triangles in mm, albedo per vertex, part per face.

    Parameters
    ----------
    vertices_mm : (V, 3) float32
        Vertex positions in the model frame, mm.
    faces : (F, 3) int32
        Vertex indices per triangle.
    vertex_colors : (V, 3) uint8
        Albedo per vertex (RGB).
    face_part : (F,) int16
        Index into ``parts`` for every triangle.
    parts : tuple of Part
        Parts, ``parts[i].index == i``.
    name : str
        Model name.
    symmetry_order : int
        Rotational order about the model z axis for the geometry alone (1 = none); informs pose search.
    ignore_regions : tuple of IgnoreBox
        Don't-care regions, not judged by the inspection (see :meth:`with_ignore_regions`).
    """

    vertices_mm: np.ndarray
    faces: np.ndarray
    vertex_colors: np.ndarray
    face_part: np.ndarray
    parts: tuple[Part, ...]
    name: str = "model"
    symmetry_order: int = 1
    ignore_regions: tuple[IgnoreBox, ...] = ()

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices_mm, dtype=np.float32)
        f = np.ascontiguousarray(self.faces, dtype=np.int32)
        c = np.ascontiguousarray(self.vertex_colors, dtype=np.uint8)
        fp = np.ascontiguousarray(self.face_part, dtype=np.int16)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise ModelError(f"model '{self.name}': vertices must be (V, 3) with V > 0, got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ModelError(f"model '{self.name}': faces must be (F, 3) with F > 0, got {f.shape}")
        if not np.all(np.isfinite(v)):
            raise ModelError(f"model '{self.name}': vertices contain NaN or inf")
        if f.min() < 0 or f.max() >= len(v):
            raise ModelError(f"model '{self.name}': face indices outside [0, {len(v)})")
        if c.shape != v.shape:
            raise ModelError(f"model '{self.name}': vertex_colors must be {v.shape}, got {c.shape}")
        if fp.shape != (len(f),):
            raise ModelError(f"model '{self.name}': face_part must be ({len(f)},), got {fp.shape}")
        if not self.parts or fp.min() < 0 or fp.max() >= len(self.parts):
            raise ModelError(f"model '{self.name}': face_part values must index parts (0..{len(self.parts) - 1})")
        for i, p in enumerate(self.parts):
            if p.index != i:
                raise ModelError(f"model '{self.name}': part {p.name!r} has index {p.index}, expected {i}")
        for arr, name in ((v, "vertices_mm"), (f, "faces"), (c, "vertex_colors"), (fp, "face_part")):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "parts", tuple(self.parts))

    # ------------------------------------------------------------------ geometry summaries
    @property
    def n_faces(self) -> int:
        return len(self.faces)

    @cached_property
    def bounds_mm(self) -> np.ndarray:
        """(2, 3) axis-aligned bounds [min, max] in mm."""
        return np.stack([self.vertices_mm.min(0), self.vertices_mm.max(0)]).astype(np.float64)

    @cached_property
    def extent_mm(self) -> np.ndarray:
        """(3,) box size in mm."""
        ext: np.ndarray = self.bounds_mm[1] - self.bounds_mm[0]
        return ext

    @cached_property
    def diameter_mm(self) -> float:
        """Largest distance between two vertices (BOP ``diameter``), mm; exact on the convex hull."""
        pts = self.vertices_mm.astype(np.float64)
        if len(pts) > 4:
            try:
                from scipy.spatial import ConvexHull

                pts = pts[ConvexHull(pts).vertices]
            except Exception:  # degenerate (flat) models: fall back to all vertices
                pass
        if len(pts) > 4000:
            pts = pts[np.random.default_rng(0).choice(len(pts), 4000, replace=False)]
        best = 0.0
        for i in range(0, len(pts), 512):
            d = np.linalg.norm(pts[i : i + 512, None] - pts[None], axis=-1)
            best = max(best, float(d.max()))
        return best

    @cached_property
    def face_normals(self) -> np.ndarray:
        """(F, 3) float32 unit normals (right-handed winding)."""
        tri = self.vertices_mm[self.faces].astype(np.float64)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        unit: np.ndarray = (n / np.maximum(norm, 1e-12)).astype(np.float32)
        return unit

    @cached_property
    def face_areas_mm2(self) -> np.ndarray:
        tri = self.vertices_mm[self.faces].astype(np.float64)
        areas: np.ndarray = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        return areas

    @cached_property
    def orientation(self) -> int:
        """+1 when every part is closed with outward faces, -1 when closed with inward faces, 0 otherwise.

        Renderers may cull back faces of closed meshes (a camera outside them cannot see a back face).
        """
        try:
            mesh = self.to_trimesh()
            if not (mesh.is_watertight and mesh.is_winding_consistent):
                return 0
            vol = float(mesh.volume)
        except Exception:
            return 0
        return 1 if vol > 0 else (-1 if vol < 0 else 0)

    def part_index(self, name: str) -> int:
        for p in self.parts:
            if p.name == name:
                return p.index
        raise ModelError(f"model '{self.name}' has no part named {name!r}; parts: {[p.name for p in self.parts]}")

    def to_trimesh(self, part: int | None = None) -> trimesh.Trimesh:
        """The model (or one part) as a ``trimesh.Trimesh`` with vertex colours."""
        import trimesh

        faces = self.faces if part is None else self.faces[self.face_part == part]
        mesh = trimesh.Trimesh(
            vertices=self.vertices_mm, faces=faces, vertex_colors=self.vertex_colors, process=False
        )
        if part is not None:
            mesh.remove_unreferenced_vertices()
        return mesh

    def sample_surface(self, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(n, 3) float64 points sampled uniformly on the surface (area-weighted), mm, and their (n, 3) face
        normals."""
        pts, idx = _sample_triangles(self.vertices_mm, self.faces, self.face_areas_mm2, n,
                                     np.random.default_rng(seed))
        return pts, self.face_normals[idx].astype(np.float64)

    def sample_points(self, n: int, seed: int = 0) -> np.ndarray:
        """(n, 3) float64 points sampled uniformly on the surface (area-weighted), mm."""
        return self.sample_surface(n, seed)[0]

    @cached_property
    def part_spins(self) -> tuple[Spin | None, ...]:
        """Per part, its rotational symmetry (:func:`~twinspect.cad.symmetry.part_spin`: a bolt, a bearing, a
        shaft), found in its geometry on first use; None for a part without one."""
        from twinspect.cad.symmetry import part_spin

        out: list[Spin | None] = []
        for p in range(len(self.parts)):
            mine = self.face_part == p
            sub, area = self.faces[mine], self.face_areas_mm2[mine]
            if not len(sub) or area.sum() <= 0:
                out.append(None)
                continue
            tri = self.vertices_mm[sub].astype(np.float64)
            pts, _ = _sample_triangles(self.vertices_mm, sub, area, _SPIN_SAMPLES, np.random.default_rng(p))
            centre = (area[:, None] * tri.mean(1)).sum(0) / area.sum()
            out.append(part_spin(pts, centre_mm=centre))
        return tuple(out)

    @cached_property
    def vertex_part(self) -> np.ndarray:
        """(V,) int16: the part of every vertex (of the first face that uses it; -1 for unused vertices)."""
        out = np.full(len(self.vertices_mm), -1, np.int16)
        out[self.faces[::-1].reshape(-1)] = np.repeat(self.face_part[::-1], 3)
        return out

    def with_part_transforms(self, transforms: dict[int, np.ndarray]) -> TwinModel:
        """This model with part ``p``'s vertices moved by the model-frame rigid transform ``transforms[p]``
        ((4, 4)); the same faces, colours and parts (renderers can update it in place)."""
        if not transforms:
            return self
        v = self.vertices_mm.astype(np.float64)
        vp = self.vertex_part
        for part, T in transforms.items():
            M = np.asarray(T, np.float64)
            sel = vp == part
            v[sel] = v[sel] @ M[:3, :3].T + M[:3, 3]
        return replace(self, vertices_mm=v.astype(np.float32))

    def with_part_geometry(self, part: int, other: int) -> TwinModel:
        """This model with part ``part``'s geometry replaced by part ``other``'s, carried from ``other``'s frame
        into ``part``'s (:attr:`Part.frame`) and in ``other``'s colours: what the camera sees when ``other``
        stands in ``part``'s place. ``part`` keeps its index and name."""
        return self.with_parts_geometry({part: other})

    def with_parts_geometry(self, places: Mapping[int, int]) -> TwinModel:
        """This model with each place ``part`` holding part ``places[part]``'s geometry (of this model, carried
        from its frame into ``part``'s, in its colours), as :meth:`with_part_geometry` for several places at
        once: ``{p: q, q: p}`` is the two parts trading places."""
        for part, other in places.items():
            if not (0 <= part < len(self.parts) and 0 <= other < len(self.parts)):
                raise ModelError(f"model '{self.name}' has no parts {part} and {other}")
        return self.with_parts_placed({part: (other, self.parts[part].frame_matrix
                                              @ np.linalg.inv(self.parts[other].frame_matrix))
                                       for part, other in places.items()})

    def with_parts_placed(self, places: Mapping[int, tuple[int, np.ndarray]]) -> TwinModel:
        """This model with each place ``part`` holding part ``other``'s geometry moved by ``T`` (4x4, model
        frame, mm), in ``other``'s colours, for ``places[part] = (other, T)``; ``part`` keeps its index and name."""
        for part, (other, _) in places.items():
            if not (0 <= part < len(self.parts) and 0 <= other < len(self.parts)):
                raise ModelError(f"model '{self.name}' has no parts {part} and {other}")
        keep = ~np.isin(self.face_part, list(places))
        verts, faces, cols = [self.vertices_mm], [self.faces[keep]], [self.vertex_colors]
        fparts = [self.face_part[keep]]
        n = len(self.vertices_mm)
        for part, (other, T) in places.items():
            T = np.asarray(T, np.float64)
            f_other = self.faces[self.face_part == other]
            used, inv = np.unique(f_other.reshape(-1), return_inverse=True)
            verts.append((self.vertices_mm[used].astype(np.float64) @ T[:3, :3].T + T[:3, 3]).astype(np.float32))
            faces.append(inv.reshape(-1, 3) + n)
            cols.append(self.vertex_colors[used])
            fparts.append(np.full(len(f_other), part, np.int16))
            n += len(used)
        return TwinModel(np.concatenate(verts), np.concatenate(faces), np.concatenate(cols),
                         np.concatenate(fparts), self.parts, name=self.name, symmetry_order=self.symmetry_order,
                         ignore_regions=self.ignore_regions)

    def with_ignore_regions(
        self, regions: Iterable[IgnoreBox | tuple[Sequence[float], Sequence[float]]]
    ) -> TwinModel:
        """This model with ``regions`` (IgnoreBox, or ``(min_mm, max_mm)`` pairs) as its don't-care regions."""
        boxes = tuple(r if isinstance(r, IgnoreBox) else IgnoreBox(_xyz(r[0]), _xyz(r[1])) for r in regions)
        return replace(self, ignore_regions=boxes)

    @staticmethod
    def merge(parts_meshes: list[tuple[Part, np.ndarray, np.ndarray, np.ndarray]], name: str,
              symmetry_order: int = 1, ignore_regions: tuple[IgnoreBox, ...] = ()) -> TwinModel:
        """Concatenate ``(part, vertices_mm, faces, vertex_colors)`` tuples into one model."""
        verts, faces, cols, fparts, parts = [], [], [], [], []
        offset = 0
        for i, (part, v, f, c) in enumerate(parts_meshes):
            parts.append(replace(part, index=i))
            verts.append(np.asarray(v, np.float32))
            faces.append(np.asarray(f, np.int64) + offset)
            cols.append(np.asarray(c, np.uint8))
            fparts.append(np.full(len(f), i, np.int16))
            offset += len(v)
        return TwinModel(
            np.concatenate(verts), np.concatenate(faces), np.concatenate(cols), np.concatenate(fparts),
            tuple(parts), name=name, symmetry_order=symmetry_order, ignore_regions=tuple(ignore_regions),
        )


def _sample_triangles(vertices: np.ndarray, faces: np.ndarray, areas: np.ndarray, n: int,
                      rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) float64 points sampled uniformly (area-weighted) on the triangles ``faces`` of ``vertices``, and
    the index of the triangle each lies on."""
    idx = rng.choice(len(areas), size=n, p=areas / areas.sum())
    tri = vertices[faces[idx]].astype(np.float64)
    r1, r2 = rng.random((2, n, 1))
    s = np.sqrt(r1)
    return (1 - s) * tri[:, 0] + s * (1 - r2) * tri[:, 1] + s * r2 * tri[:, 2], idx

