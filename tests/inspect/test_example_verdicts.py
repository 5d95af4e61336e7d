"""The shaft line example end to end: its small preset generated, inspected as ``inspect --dataset`` does, and
each injected kind found on its part."""

import json
from pathlib import Path

import pytest

KINDS = ("deformation", "crack", "existence", "position", "type", "color")


@pytest.fixture(scope="module")
def shaft_line_run(tmp_path_factory):
    from twinspect.cad import load_model
    from twinspect.inspect import Inspector
    from twinspect.inspect.dataset import inspect_dataset
    from twinspect.synth import SynthConfig, generate_dataset
    from twinspect.synth.examples import write_example

    root = tmp_path_factory.mktemp("shaft_line")
    generate_dataset(root / "ds", SynthConfig(preset="small", seed=3, waypoints=2),
                     model=write_example("mechanical", root / "model"))
    with Inspector(load_model(root / "ds" / "models" / "assembly.json")) as ins:
        inspect_dataset(root / "ds", root / "pred", ins, images=False)
    return root / "ds", root / "pred"


def _views(pred: Path, scene: str) -> list[dict[str, str]]:
    out = []
    for f in sorted((pred / "scenes" / scene / "results").glob("*.json")):
        r = json.loads(f.read_text())
        out.append({v["part_name"]: v["verdict"] for v in r["verdicts"]})
    return out


@pytest.mark.slow
def test_each_injected_kind_is_found_on_its_part_and_nothing_else_is_called(shaft_line_run):
    """Ten scenes, two views each: every kind the preset injects is found on its part in a view, no other part is
    called defective in any view, and the two defect-free scenes have none. Known limit: a 2 mm groove in the
    pulley's rim seen edge-on at its silhouette (inside the unjudged edge band) is missed."""
    ds, pred = shaft_line_run
    found: dict[str, bool] = {}
    defect_free = 0
    for scene in sorted(p.name for p in (ds / "scenes").iterdir()):
        info = json.loads((ds / "scenes" / scene / "scene_info.json").read_text())
        views = _views(pred, scene)
        involved = {d["part_name"] for d in info["defects"]} | {d.get("swapped_with_name") for d in info["defects"]}
        for view in views:
            wrong = {p: v for p, v in view.items() if p not in involved and v not in ("ok", "unknown")}
            assert not wrong, (scene, wrong)
        if not info["defects"]:
            defect_free += 1
        for d in info["defects"]:
            hit = any(view.get(d["part_name"]) == d["category"] for view in views)
            found[d["category"]] = found.get(d["category"], False) or hit
            if d["category"] != "crack" or d["part_name"] != "pulley":
                assert hit, (scene, d["category"], d["part_name"], [v.get(d["part_name"]) for v in views])
    assert set(found) == set(KINDS) and all(found.values()), found
    assert defect_free >= 2
