"""The generator on assemblies it was not written for: derived defect kinds, plans, and bad input."""

import json

import numpy as np
import pytest

from tests.synth.assemblies import box_part, plate_with_blocks, write_assembly, write_ply
from twinspect.core.errors import ModelError, TwinspectError
from twinspect.synth import SynthConfig, generate_dataset
from twinspect.synth.plan import build_plan, scene_specs

CFG = SynthConfig(preset="small", seed=1, waypoints=1)


def _info(root):
    return json.loads((root / "dataset_info.json").read_text())


@pytest.fixture(scope="module")
def blocks(tmp_path_factory):
    root = tmp_path_factory.mktemp("blocks")
    path = plate_with_blocks(root / "model")
    info = generate_dataset(root / "ds", CFG, model=path)
    return root / "ds", info


def test_blocks_every_kind_applies_and_validates(blocks):
    from twinspect.annotations import validate_dataset

    root, info = blocks
    kinds = info["defect_kinds"]
    assert all(v["applies"] for v in kinds.values()), kinds
    assert info["assembly"]["base_part"] == 0 and info["assembly"]["targets"] == [1, 2, 3, 4]
    assert info["defect_model"] == "derived" and info["notes"] == []
    report = validate_dataset(root)
    assert report.ok, report.lines()
    seen = {}
    for p in sorted((root / "scenes").glob("*/scene_info.json")):
        for d in json.loads(p.read_text())["defects"]:
            seen[d["category"]] = d
            assert "coil" not in d and 1 <= d["part"] <= 4
            if d["category"] == "deformation":
                assert d["measured"]["volume_cm3"] == pytest.approx(d["volume_cm3"], rel=0.02)
            if d["category"] == "crack":
                assert abs(d["measured"]["depth_mm"] - d["depth_mm"]) <= 0.5
            if d["category"] == "position":
                assert d["measured"]["offset_mm"] >= 3 or d["measured"]["rotation_deg"] >= 5
            if d["category"] == "type":
                assert d["swapped_with_part"] != d["part"] and d["mode"] in ("trade", "replace")
    assert set(seen) == {"deformation", "crack", "existence", "position", "type", "color"}


def test_blocks_gt_pose_matches_the_depth(blocks):
    """A defect-free frame at its GT pose differs from the twin by sensor noise only."""
    import cv2

    from twinspect.cad import load_assembly
    from twinspect.io import load_bop_frame
    from twinspect.render import create_renderer

    root, _ = blocks
    scene = root / "scenes" / "000008"
    model = load_assembly(root / "models" / "assembly.json")
    frame, gt, _ = load_bop_frame(scene, 0, root / "camera.json")
    r = create_renderer(model).render(gt[0].pose, frame.intrinsics)
    inner = (cv2.erode(r.mask.astype(np.uint8), np.ones((5, 5))) > 0) & frame.valid
    assert inner.sum() > 2000
    assert abs(np.median((frame.depth_mm - r.depth_mm)[inner])) < 0.05


def test_one_part_lying_in_its_stable_pose(tmp_path):
    """A lone mesh drawn standing on a corner: laid on a stable face, no existence / position / type."""
    import cv2
    import trimesh

    from twinspect.cad import load_assembly
    from twinspect.io import load_bop_frame
    from twinspect.render import create_renderer

    m = trimesh.creation.box(extents=(80, 50, 30))
    m.apply_transform(trimesh.transformations.rotation_matrix(0.6, [1, 1, 0]))
    write_ply(tmp_path / "m" / "meshes" / "part.ply", m.vertices, m.faces)
    path = write_assembly(tmp_path / "m", [{"name": "part", "type": "part", "color": [180, 120, 60],
                                            "mesh": "meshes/part.ply"}])
    info = generate_dataset(tmp_path / "ds", CFG, model=path, scene_ids=[0, 5])
    kinds = info["defect_kinds"]
    assert not kinds["type"]["applies"] and not kinds["existence"]["applies"] and not kinds["position"]["applies"]
    assert kinds["color"]["applies"] and kinds["deformation:1"]["applies"] and kinds["crack:10"]["applies"]
    assert info["layout"]["resting"].startswith("most probable stable pose")
    assert any("type does not apply" in n for n in info["notes"])
    frame, gt, _ = load_bop_frame(tmp_path / "ds" / "scenes" / "000005", 0, tmp_path / "ds" / "camera.json")
    r = create_renderer(load_assembly(tmp_path / "ds" / "models" / "assembly.json")).render(gt[0].pose,
                                                                                              frame.intrinsics)
    inner = (cv2.erode(r.mask.astype(np.uint8), np.ones((5, 5))) > 0) & frame.valid
    assert inner.sum() > 2000 and abs(np.median((frame.depth_mm - r.depth_mm)[inner])) < 0.05


def test_part_with_no_faces_is_a_clear_error(tmp_path):
    write_ply(tmp_path / "meshes" / "empty.ply", np.random.default_rng(0).random((5, 3)), np.zeros((0, 3), int))
    path = write_assembly(tmp_path, [box_part("plate", (100, 100, 10), (0, 0, 5)),
                                     {"name": "ghost", "type": "ghost", "color": [1, 2, 3],
                                      "mesh": "meshes/empty.ply"}])
    with pytest.raises(ModelError, match=r"ghost.*no triangles"):
        generate_dataset(tmp_path / "ds", CFG, model=path)
    assert not (tmp_path / "ds").exists()


def test_non_watertight_mesh_is_noted_and_skipped_for_booleans(tmp_path):
    import trimesh

    cup = trimesh.creation.box(extents=(40, 40, 30))
    cup = trimesh.Trimesh(cup.vertices, cup.faces[:-2], process=False)  # one face open
    write_ply(tmp_path / "m" / "meshes" / "open.ply", cup.vertices, cup.faces)
    parts = [box_part("plate", (160, 120, 10), (0, 0, 5), (90, 95, 100)),
             {"name": "open_box", "type": "open_box", "color": [200, 60, 40], "mesh": "meshes/open.ply",
              "pose": {"t_mm": [-40, 0, 25]}},
             box_part("block", (40, 40, 30), (40, 0, 25), (40, 90, 200))]
    info = generate_dataset(tmp_path / "ds", CFG, model=write_assembly(tmp_path / "m", parts), scene_ids=[0])
    assert any("'open_box'" in n and "not watertight" in n for n in info["notes"])
    assert info["assembly"]["parts"][1]["watertight"] is False
    for key in ("deformation:1", "crack:3"):
        assert "open_box" not in info["defect_kinds"][key]["parts"] and "block" in info["defect_kinds"][key]["parts"]
    assert "open_box" in info["defect_kinds"]["existence"]["parts"]


@pytest.mark.parametrize("size, words", [(5000.0, "cannot see all of it"), (5.0, "expected at least")])
def test_assembly_of_5_m_or_5_mm_is_a_clear_error(tmp_path, size, words):
    path = write_assembly(tmp_path, [box_part("plate", (size, size, size / 10), (0, 0, size / 20)),
                                     box_part("block", (size / 5,) * 3, (0, 0, size / 10 + size / 10))])
    with pytest.raises(ModelError, match=words) as exc:
        generate_dataset(tmp_path / "ds", CFG, model=path)
    assert "mesh_unit" in str(exc.value)


def test_overlapping_parts_are_noted(tmp_path):
    parts = [box_part("plate", (160, 120, 10), (0, 0, 5)), box_part("a", (40, 40, 30), (0, 0, 25)),
             box_part("b", (40, 40, 30), (20, 0, 25), (40, 90, 200))]
    info = generate_dataset(tmp_path / "ds", CFG, model=write_assembly(tmp_path / "m", parts), scene_ids=[0])
    assert [o["parts"] for o in info["overlaps"]] == [["a", "b"]]
    assert info["overlaps"][0]["shared_cm3"] == pytest.approx(20 * 40 * 30 / 1000, rel=0.01)
    assert any("overlap" in n for n in info["notes"])


def test_symmetry_order_the_geometry_lacks_is_noted(tmp_path):
    path = plate_with_blocks(tmp_path / "m", symmetry_order=4)
    info = generate_dataset(tmp_path / "ds", CFG, model=path, scene_ids=[9])
    assert info["symmetry"]["declared"] == 4 and info["symmetry"]["found"] is False
    assert any("symmetry_order 4" in n for n in info["notes"])
    ok = write_assembly(tmp_path / "sym", [box_part("plate", (120, 120, 10), (0, 0, 5)),
                                           *[box_part(f"b{k}", (20, 20, 20), (40 * np.cos(k * np.pi / 2),
                                                                             40 * np.sin(k * np.pi / 2), 20))
                                             for k in range(4)]], symmetry_order=4)
    assert generate_dataset(tmp_path / "ds2", CFG, model=ok, scene_ids=[9])["symmetry"]["found"] is True


def test_cli_bad_assembly_is_one_line_exit_2(tmp_path, capsys):
    from twinspect.cli import main

    path = write_assembly(tmp_path, [box_part("plate", (5000, 5000, 500), (0, 0, 250)),
                                     box_part("b", (100, 100, 100), (0, 0, 600))])
    assert main(["synth", "--model", str(path), "--out", str(tmp_path / "ds"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "mm across" in err and "Traceback" not in err
    assert main(["synth", "--model", str(tmp_path / "nope.json"), "--out", str(tmp_path / "ds"), "-q"]) == 2
    assert main(["example", "lmo-tray", "--out", str(tmp_path / "ex"), "--lmo", str(tmp_path / "none"), "-q"]) == 2
    assert "LM-O models not found" in capsys.readouterr().err


class _Fake:
    """A planner with chosen kinds (for the mix)."""

    def __init__(self, n_targets, kinds):
        self.targets = list(range(1, n_targets + 1))
        self.kinds = kinds

    def eligible(self, category, size):
        return self.targets if (category, size) in self.kinds or (category in self.kinds) else []

    def partners(self, part):
        return [t for t in self.targets if t != part]

    def draw(self, category, size, part, partner, rng):
        return {"category": category, "part": part, **({"swapped_with_part": partner} if partner else {})}


def _counts(plans):
    structural = sum(any(d["category"] in ("deformation", "crack") for d in p["defects"]) for p in plans)
    logical = [p for p in plans if p["defects"] and p["defects"][0]["category"] not in ("deformation", "crack")]
    return structural, len(logical), sum(len(p["defects"]) for p in logical), sum(not p["defects"] for p in plans)


def test_paper_mix_over_the_kinds_that_apply():
    all_kinds = {("deformation", 1.0), ("deformation", 4.0), ("crack", 3.0), ("crack", 10.0), "existence",
                 "position", "type", "color"}
    assert _counts(build_plan("paper", 3, _Fake(6, all_kinds))[0]) == (48, 37, 41, 10)
    no_type = all_kinds - {"type", ("crack", 10.0)}
    plans, notes = build_plan("paper", 3, _Fake(6, no_type))
    assert _counts(plans) == (48, 37, 41, 10) and not notes
    assert not any(d["category"] == "type" or d.get("depth_mm") == 10.0 for p in plans for d in p["defects"])
    one = {("deformation", 1.0), ("crack", 3.0), "color"}  # a single part
    plans, notes = build_plan("paper", 3, _Fake(1, one))
    assert _counts(plans) == (48, 37, 37, 10) and "instead of 41" in notes[0]
    specs, _ = scene_specs("small", lambda c, s: c == "color", 1)
    assert specs == [[("color", None)], [], []]
    with pytest.raises(TwinspectError, match="preset must be one of"):
        scene_specs("huge", lambda c, s: True, 3)
