"""CAD models and assemblies: what the digital twin is made of."""

from twinspect.cad.assembly import AssemblySpec, PartSpec, PoseSpec, primitive_mesh
from twinspect.cad.loaders import load_assembly, load_mesh, load_mesh_arrays, load_model
from twinspect.cad.model import UNIT_TO_MM, IgnoreBox, Part, Tolerance, TwinModel

__all__ = [
    "UNIT_TO_MM",
    "AssemblySpec",
    "IgnoreBox",
    "Part",
    "Tolerance",
    "PartSpec",
    "PoseSpec",
    "TwinModel",
    "load_assembly",
    "load_mesh",
    "load_mesh_arrays",
    "load_model",
    "primitive_mesh",
]
