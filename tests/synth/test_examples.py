"""The example assemblies: the motor through the assembly path is today's dataset; the tray and the shaft line
generate, validate and carry every kind of defect."""

import hashlib
import json
from pathlib import Path

import pytest

from tests.conftest import LMO, requires_lmo
from twinspect.synth import SynthConfig, generate_dataset
from twinspect.synth.examples import write_example

GOLDEN = Path(__file__).with_name("golden_motor_paper7.json")
ADDED_KEYS = ("part", "swapped_with_part")


def _versions():
    import importlib.metadata as md

    import cv2
    import numpy as np
    import open3d
    import trimesh

    return {"numpy": np.__version__, "open3d": open3d.__version__, "cv2": cv2.__version__,
            "trimesh": trimesh.__version__, "manifold3d": md.version("manifold3d")}


@pytest.mark.slow
def test_motor_example_gives_todays_paper_dataset(tmp_path):
    """Scenes of ``synth --preset paper --seed 7`` through ``example motor`` + ``--model`` are byte for byte those
    of the generator before assemblies (images, depth, masks, poses, models); scene_info only gains keys."""
    golden = json.loads(GOLDEN.read_text())
    if golden["versions"] != _versions():
        pytest.skip(f"golden digests were made with {golden['versions']}, this is {_versions()}")
    model = write_example("motor", tmp_path / "motor")
    root = tmp_path / "ds"
    info = generate_dataset(root, SynthConfig(preset="paper", seed=7), model=model, scene_ids=golden["scene_ids"])
    assert info["defect_model"] == "axial_flux_motor" and info["symmetry"]["found"] is True
    for name, digest in golden["files"].items():
        data = (root / name).read_bytes()
        if name.endswith("scene_info.json"):
            scene = json.loads(data)
            for d in scene["defects"]:
                assert d["part"] == d["coil"] + 1
                if "swapped_with" in d:
                    assert d["swapped_with_part"] == d["swapped_with"] + 1
                for k in ADDED_KEYS:
                    d.pop(k, None)
                if d["category"] == "crack":  # added since: the groove's width, what resolvability compares
                    assert d["measured"].pop("width_mm") == 2.0
            data = json.dumps(scene, sort_keys=True).encode()
        assert hashlib.sha256(data).hexdigest() == digest, name


@pytest.fixture(scope="module")
def mechanical(tmp_path_factory):
    root = tmp_path_factory.mktemp("mech")
    model = write_example("mechanical", root / "model")
    info = generate_dataset(root / "ds", SynthConfig(preset="small", seed=4, waypoints=2), model=model)
    return root / "ds", info


def _check_dataset(root: Path, info: dict, n_parts: int) -> None:
    from twinspect.annotations import validate_dataset
    from twinspect.cad import load_assembly

    report = validate_dataset(root)
    assert report.ok, report.lines()
    assert len(load_assembly(root / "models" / "assembly.json").parts) == n_parts
    assert all(v["applies"] for v in info["defect_kinds"].values()), info["defect_kinds"]
    annotated = set()
    for p in sorted((root / "scenes").glob("*/defects.json")):
        data = json.loads(p.read_text())
        cats = {c["id"]: c["name"] for c in data["categories"]}
        annotated |= {cats[a["category_id"]] for a in data["annotations"]}
    assert annotated == {"deformation", "crack", "existence", "position", "type", "color"}
    for p in sorted((root / "scenes").glob("*/scene_info.json")):
        for d in json.loads(p.read_text())["defects"]:
            if d["category"] == "deformation":
                assert d["measured"]["volume_cm3"] == pytest.approx(d["volume_cm3"], rel=0.02)
            if d["category"] == "crack":
                assert d["depth_mm"] - 0.5 <= d["measured"]["depth_mm"] <= d["depth_mm"] + 3.0


def test_mechanical_example_generates_and_validates(mechanical):
    root, info = mechanical
    _check_dataset(root, info, 13)
    assert info["assembly"]["base_part"] == 0 and len(info["assembly"]["targets"]) == 12
    assert len({p["type"] for p in info["assembly"]["parts"]}) >= 4
    assert info["overlaps"] == [] and info["notes"] == [] and info["symmetry"]["found"] is True
    assert 500 < info["layout"]["camera_distance_mm"][0] < info["layout"]["camera_distance_mm"][1] < 1000


def test_example_cli(tmp_path, capsys):
    from twinspect.cli import main

    assert main(["example", "mechanical", "--out", str(tmp_path / "m"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["assembly"].endswith("assembly.json")
    assert main(["example", "gearbox", "--out", str(tmp_path / "g"), "-q"]) == 2
    assert "motor, lmo-tray, mechanical" in capsys.readouterr().err


@pytest.mark.slow
@requires_lmo()
def test_lmo_tray_example_generates_and_validates(tmp_path):
    model = write_example("lmo-tray", tmp_path / "model", lmo=LMO)
    spec = json.loads(model.read_text())
    assert len(spec["parts"]) == 9 and all(".." in p["mesh"] or p["mesh"].startswith("/")
                                           for p in spec["parts"][1:])  # referenced, not copied
    info = generate_dataset(tmp_path / "ds", SynthConfig(preset="small", seed=4, waypoints=1), model=model,
                            scene_ids=list(range(8)))  # the 8 defect scenes
    _check_dataset(tmp_path / "ds", info, 9)
    assert info["assembly"]["base_part"] == 0 and info["notes"] == []
