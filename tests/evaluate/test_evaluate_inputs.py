"""evaluate checks what it reads: result and scene files field by field, predictions of the same dataset and the
same frames; a missing prediction is an error, or with allow_missing counted as missing (never as "no defect")."""

import json
import shutil

import pytest

from twinspect.cli import main
from twinspect.core import DataFormatError
from twinspect.evaluate.defects import evaluate_dataset


@pytest.fixture
def copies(small_inspected, tmp_path):
    ds, pred = small_inspected
    shutil.copytree(ds, tmp_path / "ds")
    shutil.copytree(pred, tmp_path / "pred")
    return tmp_path / "ds", tmp_path / "pred"


def _edit(path, fn):
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def test_complete_predictions(copies):
    report = evaluate_dataset(*copies)
    assert report["n_frames"] == 4 and report["missing"] == {"frames": 0, "scenes": []}


@pytest.mark.parametrize("case, message", [
    ("empty result", r"results/000000\.json: file is empty"),
    ("result without verdicts", r"results/000000\.json: verdicts: expected a list"),
    ("result with a part index 99", r"results/000000\.json: verdicts\[3\]\.part_index: expected a part index 0\.\.12"),
    ("result of another image", r"results/000000\.json: im_id: expected 0 .* describe different frames"),
    ("corrupt scene_info", r"scene_info\.json: not valid JSON"),
    ("scene_info with coil 40", r"scene_info\.json: defects\[0\]\.coil: expected a coil number 0\.\.11, got 40"),
    ("predicted image of another size", r"defects\.json: images: image 1 is scene 4 im 1, 320x480 px; the ground "
                                        r"truth .* has scene 4 im 1, 640x480 px"),
    ("predicted image not in the ground truth", r"image 7 \(scene 4, im 7\) is not in the ground truth"),
])
def test_broken_inputs_name_file_and_field(copies, case, message):
    ds, pred = copies
    res = pred / "scenes" / "000004" / "results" / "000000.json"
    pdef = pred / "scenes" / "000004" / "defects.json"
    if case == "empty result":
        res.write_bytes(b"")
    elif case == "result without verdicts":
        _edit(res, lambda d: d.pop("verdicts"))
    elif case == "result with a part index 99":
        _edit(res, lambda d: d["verdicts"][3].update(part_index=99))
    elif case == "result of another image":
        _edit(res, lambda d: d.update(im_id=1))
    elif case == "corrupt scene_info":
        (ds / "scenes" / "000004" / "scene_info.json").write_text("{bad")
    elif case == "scene_info with coil 40":
        _edit(ds / "scenes" / "000004" / "scene_info.json", lambda d: d["defects"][0].update(coil=40))
    elif case == "predicted image of another size":
        def resize(d):
            d["images"][1].update(width=320)
            d["annotations"] = [a for a in d["annotations"] if a["image_id"] != 1]
        _edit(pdef, resize)
    else:
        _edit(pdef, lambda d: d["images"].append({**d["images"][0], "id": 7, "im_id": 7}))
    with pytest.raises(DataFormatError, match=message):
        evaluate_dataset(ds, pred)


def test_predictions_of_another_dataset(copies):
    ds, pred = copies
    _edit(ds / "dataset_info.json", lambda d: d.update(seed=99))
    with pytest.raises(DataFormatError, match=r"predictions of another dataset .* run twinspect inspect --dataset"):
        evaluate_dataset(ds, pred)


def _drop_image(pred, image_id):
    def drop(d):
        d["images"] = [im for im in d["images"] if im["id"] != image_id]
        d["annotations"] = [a for a in d["annotations"] if a["image_id"] != image_id]
    _edit(pred / "scenes" / "000004" / "defects.json", drop)


@pytest.mark.parametrize("how", ["image left out of defects.json", "result file missing", "scene missing"])
def test_missing_predictions(copies, how):
    ds, pred = copies
    full = evaluate_dataset(ds, pred)
    if how == "image left out of defects.json":
        _drop_image(pred, 1)
    elif how == "result file missing":
        (pred / "scenes" / "000004" / "results" / "000001.json").unlink()
    else:
        shutil.rmtree(pred / "scenes" / "000004")
    with pytest.raises(DataFormatError, match=r"no prediction for .* pass --allow-missing"):
        evaluate_dataset(ds, pred)
    report = evaluate_dataset(ds, pred, allow_missing=True)
    n_missing = 2 if how == "scene missing" else 1
    assert report["missing"]["frames"] == n_missing and report["missing"]["scenes"][0]["scene_id"] == 4
    assert report["n_frames"] == 4 - n_missing
    n_parts = len(full["verdicts"]["confusion"])  # per-frame pairs: one per part
    assert sum(map(sum, (r.values() for r in report["verdicts"]["confusion"].values()))) == \
        sum(map(sum, (r.values() for r in full["verdicts"]["confusion"].values()))) - 13 * n_missing
    assert n_parts == 8
    for cat, v in report["mean_iou"].items():  # a missing frame is not scored as an empty prediction
        assert v["n_images"] <= full["mean_iou"][cat]["n_images"]
        assert v["mean_iou"] >= full["mean_iou"][cat]["mean_iou"] - 0.5


def test_cli_allow_missing(copies, capsys):
    ds, pred = copies
    _drop_image(pred, 1)
    assert main(["evaluate", "--dataset", str(ds), "--predictions", str(pred), "-q"]) == 2
    assert "pass --allow-missing" in capsys.readouterr().err
    assert main(["evaluate", "--dataset", str(ds), "--predictions", str(pred), "--allow-missing"]) == 0
    assert "1 frames of 1 scenes have no prediction: not scored" in " ".join(capsys.readouterr().out.split())
    assert main(["evaluate", "--dataset", str(ds), "--predictions", str(pred), "--allow-missing", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["missing"]["frames"] == 1
