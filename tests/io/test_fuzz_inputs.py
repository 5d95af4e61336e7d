"""Property: any file content given as an input (assembly, camera, pose, defects.json, categories, BOP scene
files, models_info, result and scene-info files, station files) gives a result or a TwinspectError, never another
exception.

The ``ci`` profile (default) tries a few hundred derandomised inputs per format; ``TWINSPECT_FUZZ=long`` 5,000
fresh ones (see ``tests/conftest.py``). Inputs are mostly valid documents a few edits away (a field of another
type, an odd number, a missing key, deeper nesting) and their bytes cut short or flipped.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from hypothesis import given

from tests.io.strategies import documents
from twinspect.annotations import CategoryTree, build_annotation, new_defect_file, read_defects
from twinspect.cad import load_assembly
from twinspect.core import TwinspectError
from twinspect.evaluate.inputs import read_result, read_scene_truth
from twinspect.io import read_camera_json, read_models_info, read_scene_camera, read_scene_gt
from twinspect.pose import read_pose_file

I3 = [1, 0, 0, 0, 1, 0, 0, 0, 1]
CAMERA = {"cx": 325.26, "cy": 242.05, "depth_scale": 0.1, "fx": 572.41, "fy": 573.57, "height": 480, "width": 640}
ASSEMBLY = {
    "name": "fuzz", "mesh_unit": "mm", "symmetry_order": 2,
    "tolerance": {"position_mm": 2, "rotation_deg": 5},
    "parts": [
        {"name": "plate", "type": "plate", "color": [90, 90, 95], "mesh": "tet.ply", "unit": "cm"},
        {"name": "box", "type": "b", "color": [200, 60, 40], "primitive": {"kind": "box", "size_mm": [20, 12, 8]},
         "pose": {"R": I3, "t_mm": [60, 0, 9]}, "tolerance": {"position_mm": 1}},
        {"name": "cyl", "type": "c", "color": [1, 2, 3],
         "primitive": {"kind": "cylinder", "radius_mm": 5, "height_mm": 12, "sections": 8}},
        {"name": "ring", "type": "r", "color": [4, 5, 6],
         "primitive": {"kind": "annulus", "inner_radius_mm": 2, "outer_radius_mm": 4, "height_mm": 1, "sections": 8}},
        {"name": "ball", "type": "s", "color": [7, 8, 9], "primitive": {"kind": "sphere", "radius_mm": 3,
                                                                         "subdivisions": 1}},
    ],
    "ignore_regions": [{"name": "cable", "min_mm": [70, -5, 0], "max_mm": [80, 5, 10]},
                       {"min_mm": [0, 0, 0], "max_mm": [1, 1, 1], "part": "box"}],
}
POSES = [
    {"R": I3, "t_mm": [1, 2, 500]},
    [{"R": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "t_mm": [0, 0, 400]}, {"cam_R_m2c": I3, "cam_t_m2c": [0, 0, 1]}],
    {"cam_R_m2c": I3, "cam_t_m2c": [0, 0, 450], "obj_id": 5},
    {"0": [{"cam_R_m2c": I3, "cam_t_m2c": [0, 0, 450], "obj_id": 1}]},
]
CATEGORIES = [{"id": 9, "name": "scratch", "parent": "structural"}, {"id": 10, "name": "dent", "parent": 9},
              {"id": 20, "name": "cosmetic", "parent": None, "geometry": "polygon"}]
SCENE_CAMERA = {"0": {"cam_K": [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1], "depth_scale": 0.1,
                      "cam_R_w2c": I3, "cam_t_w2c": [0, 0, 450]},
                "1": {"cam_K": [572.4, 0, 325.3, 0, 573.6, 242.0, 0, 0, 1], "depth_scale": 0.1}}
SCENE_GT = {"0": [{"cam_R_m2c": I3, "cam_t_m2c": [0, 0, 450], "obj_id": 1}], "1": []}
MODELS_INFO = {"1": {"diameter": 172.1, "min_x": -80.0, "size_x": 160.0}}
PARTS = ["plate", *[f"coil_{i:02d}" for i in range(12)]]
RESULT = {
    "pose": {"R": I3, "t_mm": [0, 0, 450]}, "pose_status": "ok", "pose_source": "global", "reason": "",
    "verdicts": [{"part_index": i, "part_name": n, "part_type": "t", "verdict": v, "score": 0.9, "evidence": {}}
                 for i, (n, v) in enumerate(zip(PARTS, ["ok", "crack", "unknown"] + ["ok"] * 10, strict=True))]
                + [{"part_index": 3, "part_name": "coil_02", "part_type": "t", "verdict": "ok", "score": 0.5,
                    "evidence": {"limits": {"crack_width_mm": 4.1, "crack_depth_mm": 1.0, "offset_mm": 2.0}}}],
    "timings_ms": {"total": 101.5, "icp": 20.0}, "peak_rss_mb": 612.3, "scene_id": 4, "im_id": 0,
}
SCENE_INFO = {"scene_id": 4, "defects": [{"category": "type", "coil": 1, "swapped_with": 5, "measured": {}},
                                         {"category": "crack", "coil": 3, "depth_mm": 3.0}],
              "world_from_motor": {"R": I3, "t_mm": [0, 0, 0]}}
SCENE_INFO_PARTS = {"scene_id": 2, "defects": [  # any assembly: part indices (synth --model)
    {"category": "type", "part": 2, "swapped_with_part": 6, "mode": "trade", "measured": {}},
    {"category": "position", "part": 4, "offset_mm": [3.0, -1.0, 0.0], "rotation_deg": 0.0,
     "measured": {"offset_mm": 3.2, "rotation_deg": 0.1}},
    {"category": "crack", "part": 3, "depth_mm": 3.0, "measured": {"width_mm": 2.0, "depth_mm": 2.9}}]}


STATION = {"format_version": "1.0", "model": "motor", "frames": 3, "created": "2026-12-15T10:00:00+00:00",
           "sensor": {"noise_mm": 0.2, "noise_exponent": 2.0, "step_mm": 0.1, "step_exponent": 1.0, "ref_mm": 450.0,
                      "dropout_fraction": 0.01, "bleed_px": 2, "range_mm": [400.0, 500.0], "source": "station"},
           "parts": {"plate": {"depth_bias_mm": -0.1, "depth_spread_mm": 0.3, "delta_e_own": 4.2, "frames": 3},
                     "coil_00": {"depth_bias_mm": 0.05, "depth_spread_mm": 0.25, "delta_e_own": None, "frames": 2}}}


def _defects_seed() -> dict:
    mask = np.zeros((24, 32), bool)
    mask[4:12, 6:20] = True
    anns = [build_annotation(mask, "crack", annotation_id=1, image_id=0, part=(3, "coil_02"),
                             attributes={"depth_mm": 3.0}),
            build_annotation(mask, "type", annotation_id=2, image_id=1, part=(2, "coil_01"),
                             attributes={"swapped_with": "coil_05"}, score=0.8)]
    images = [{"id": k, "file_name": f"rgb/{k:06d}.png", "width": 32, "height": 24, "scene_id": 4, "im_id": k}
              for k in (0, 1)]
    return new_defect_file(images, anns, info={"note": "fuzz"}).model_dump(mode="json")


DEFECTS = _defects_seed()


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    tet = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    tet.export(d / "tet.ply")
    (d / "scene").mkdir()
    return d


def _survives(fn, *args) -> None:
    """Call ``fn``: a result or a TwinspectError is fine; anything else fails the property."""
    try:
        fn(*args)
    except TwinspectError:
        pass


@given(content=documents(CAMERA))
def test_camera_file(fuzz_dir, content):
    (fuzz_dir / "camera.json").write_bytes(content)
    _survives(read_camera_json, fuzz_dir / "camera.json")


@given(content=documents(ASSEMBLY))
def test_assembly_file(fuzz_dir, content):
    (fuzz_dir / "assembly.json").write_bytes(content)
    _survives(load_assembly, fuzz_dir / "assembly.json")


@given(content=documents(POSES[0]) | documents(POSES[1]) | documents(POSES[2]) | documents(POSES[3]))
def test_pose_file(fuzz_dir, content):
    (fuzz_dir / "pose.json").write_bytes(content)
    _survives(read_pose_file, fuzz_dir / "pose.json")


@given(content=documents(DEFECTS))
def test_defects_file(fuzz_dir, content):
    (fuzz_dir / "defects.json").write_bytes(content)
    _survives(read_defects, fuzz_dir / "defects.json", None, PARTS)


@given(content=documents(CATEGORIES))
def test_categories_file(fuzz_dir, content):
    (fuzz_dir / "defect_categories.json").write_bytes(content)
    _survives(CategoryTree.load, fuzz_dir / "defect_categories.json")


@given(content=documents(SCENE_CAMERA) | documents(SCENE_GT) | documents(MODELS_INFO))
def test_scene_files(fuzz_dir, content):
    (fuzz_dir / "scene.json").write_bytes(content)
    _survives(read_scene_camera, fuzz_dir / "scene.json", 640, 480)
    _survives(read_scene_gt, fuzz_dir / "scene.json")
    _survives(read_models_info, fuzz_dir / "scene.json")


def _resolvable_split(scene, result_path) -> None:
    """What evaluate does with both files once they are read: true sizes against the result's limits."""
    from twinspect.evaluate.defects import _below_limits, _scene_sizes

    read_scene_truth(scene, len(PARTS))
    sizes = _scene_sizes(scene, [10.0] * len(PARTS))
    _below_limits(read_result(result_path, len(PARTS)), sizes)


@given(content=documents(RESULT) | documents(SCENE_INFO) | documents(SCENE_INFO_PARTS))
def test_result_and_scene_info_files(fuzz_dir, content):
    (fuzz_dir / "result.json").write_bytes(content)
    _survives(read_result, fuzz_dir / "result.json", len(PARTS))
    (fuzz_dir / "scene" / "scene_info.json").write_bytes(content)
    _survives(read_scene_truth, fuzz_dir / "scene", len(PARTS))
    (fuzz_dir / "valid_result.json").write_text(json.dumps(RESULT))
    _survives(_resolvable_split, fuzz_dir / "scene", fuzz_dir / "valid_result.json")
    (fuzz_dir / "scene" / "scene_info.json").write_text(json.dumps(SCENE_INFO_PARTS))
    _survives(_resolvable_split, fuzz_dir / "scene", fuzz_dir / "result.json")


@given(content=documents(STATION))
def test_station_file(fuzz_dir, content):
    from twinspect.inspect.station import read_station

    (fuzz_dir / "station.json").write_bytes(content)
    _survives(read_station, fuzz_dir / "station.json")
