"""The real LM-O frame (Kinect v1, ~1 m): CLI defaults on each object with its ground-truth pose, and a kit of
five objects as one assembly whose expectation is changed (not the image) to make defects.

Masks are computed independently of the pipeline (Open3D ray casting of the changed and unchanged assemblies).
The structural changes below the frame's resolution (Kinect v1 at 1 m: ~10 mm depth threshold, 3-4 px edge band)
must not be reported, and their evidence must say the limit; larger ones must be found.
"""

import copy
import json

import numpy as np
import pytest

from tests.conftest import LMO, requires_lmo
from tests.inspect import lmo_kit as K

pytestmark = [requires_lmo(), pytest.mark.slow]


@pytest.fixture(scope="module")
def lmo():
    return K.frame_and_poses()


@pytest.fixture(scope="module")
def kit_base(lmo):
    return K.kit_spec(lmo[1])


SCENE = LMO / "test" / "000002"


def _cli_args(obj: int, pose, out, depth=None, rgb=None, camera=None) -> list[str]:
    """``twinspect inspect`` of LM-O object ``obj`` alone on image 3 (or the ``depth``, ``rgb`` and ``camera`` files
    given) from ``pose``, CLI defaults (the can's open top declared don't-care); the pose file and the outputs go
    into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "pose.json").write_text(json.dumps({"R": pose.R.reshape(-1).tolist(), "t_mm": pose.t_mm.tolist()}))
    args = ["inspect", "--model", str(LMO / "models" / f"obj_{obj:06d}.ply"), "--mesh-unit", "mm",
            "--camera", str(camera or LMO / "camera.json"), "--rgb", str(rgb or SCENE / "rgb" / "000003.png"),
            "--depth", str(depth or SCENE / "depth" / "000003.png"), "--pose", str(out / "pose.json"),
            "--out", str(out / "out"), "--json", "-q"]
    return args + (["--ignore-box", "-40,-71,8,41,77,28"] if obj == 5 else [])


def _iou(a, b):
    from twinspect.evaluate.defects import mask_iou

    return mask_iou(a, b)


@pytest.mark.parametrize("obj", [1, 5, 6, 8, 9, 10, 11, 12])
def test_each_object_alone_with_cli_defaults(obj, lmo, tmp_path, capsys):
    """The five objects over 90 % visible are ``ok`` (the can with its open top declared don't-care); the partly
    visible ones are ``ok`` or ``unknown``; none is a defect."""
    from twinspect.cli import main

    assert main(_cli_args(obj, lmo[1][obj], tmp_path)) == 0
    record = json.loads(capsys.readouterr().out)
    verdict = record["verdicts"][0]["verdict"]
    if obj in K.KIT:
        assert record["pose_status"] == "ok", record["reason"]
        assert verdict == "ok", record["verdicts"][0]["evidence"]
        assert record["sensor"]["at_mid_range"]["step_mm"] > 2.0  # the Kinect's disparity steps, measured
    else:
        assert verdict in ("ok", "unknown"), record["verdicts"][0]["evidence"]


def _other_camera(change: str, rgb: np.ndarray, depth: np.ndarray, camera: dict):
    """Image 3 as another sensor might give it: (rgb BGR uint8, depth uint16 mm, camera.json dict)."""
    import cv2

    rng = np.random.default_rng(0)
    valid = depth > 0
    if change == "a fifth of the depth dropped at random":  # speckle on dark or shiny surfaces, low ToF signal
        depth = np.where(rng.random(depth.shape) < 0.2, 0, depth)
    elif change == "depth in 5 mm steps":  # a structured-light camera farther off
        depth = np.where(valid, np.round(depth / 5.0) * 5.0, 0)
    elif change == "3 mm more depth noise":
        depth = np.where(valid, depth + rng.normal(0.0, 3.0, depth.shape), 0)
    elif change == "half the resolution":
        rgb = cv2.resize(rgb, (320, 240), interpolation=cv2.INTER_AREA)
        depth = cv2.resize(depth, (320, 240), interpolation=cv2.INTER_NEAREST)
        camera = {**camera, "width": 320, "height": 240, **{k: camera[k] / 2 for k in ("fx", "fy", "cx", "cy")}}
    elif change == "colour 3 px off the depth":  # registration
        rgb = np.roll(rgb, 3, axis=1)
    elif change == "JPEG colour at quality 40":
        rgb = cv2.imdecode(cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, 40])[1], cv2.IMREAD_COLOR)
    return rgb, np.clip(np.round(depth), 0, 65535).astype(np.uint16), camera


@pytest.mark.parametrize("change", ["a fifth of the depth dropped at random", "depth in 5 mm steps",
                                    "3 mm more depth noise", "half the resolution", "colour 3 px off the depth",
                                    "JPEG colour at quality 40"])
def test_other_cameras_frames(change, lmo, tmp_path, capsys):
    """Image 3 changed as another camera might give it: the five objects over 90 % visible stay ``ok`` with CLI
    defaults. With a fifth of the depth dropped at random every pose failed before the frame's normals were taken
    across the dropouts (a dropout took its neighbours' normals, and with them about two thirds of the matches)."""
    import cv2

    from twinspect.cli import main

    rgb, depth, camera = _other_camera(change, cv2.imread(str(SCENE / "rgb" / "000003.png")),
                                       cv2.imread(str(SCENE / "depth" / "000003.png"), cv2.IMREAD_UNCHANGED)
                                       .astype(np.float64), json.loads((LMO / "camera.json").read_text()))
    cv2.imwrite(str(tmp_path / "rgb.png"), rgb)
    cv2.imwrite(str(tmp_path / "depth.png"), depth)
    (tmp_path / "camera.json").write_text(json.dumps(camera))
    for obj in K.KIT:
        assert main(_cli_args(obj, lmo[1][obj], tmp_path / str(obj), tmp_path / "depth.png", tmp_path / "rgb.png",
                              tmp_path / "camera.json")) == 0
        record = json.loads(capsys.readouterr().out)
        assert record["pose_status"] == "ok", (obj, record["reason"])
        assert record["verdicts"][0]["verdict"] == "ok", (obj, record["verdicts"][0]["evidence"])
        if "dropped" in change:
            assert record["sensor"]["dropout_fraction"] > 0.18


def test_a_cad_without_colours(lmo, tmp_path, capsys):
    """CAD exported as STL carries no colour: each object's colour is then not judged (the yellow duck against
    a grey it never had was a false ``color``, 74.6 dE), and its geometry is judged as before: ``ok``."""
    import trimesh

    from twinspect.cli import main

    for obj in K.KIT:
        mesh = trimesh.load(LMO / "models" / f"obj_{obj:06d}.ply", process=False)
        out = tmp_path / str(obj)
        out.mkdir()
        trimesh.Trimesh(mesh.vertices, mesh.faces, process=False).export(out / "cad.stl")
        args = _cli_args(obj, lmo[1][obj], out)
        args[args.index("--model") + 1] = str(out / "cad.stl")
        assert main(args) == 0
        record = json.loads(capsys.readouterr().out)
        v = record["verdicts"][0]
        assert record["pose_status"] == "ok" and v["verdict"] == "ok", (obj, v["evidence"])
        assert "gives none" in v["evidence"]["color_reason"]


def test_kit_is_ok(lmo, kit_base, tmp_path):
    res, out = K.inspect_kit(kit_base, tmp_path, lmo[0])
    assert res.pose_status == "ok", res.reason
    assert {n: v.verdict for n, v in out.items()} == dict.fromkeys(out, "ok")
    for v in out.values():  # every part was refined locally, within its 10 mm tolerance
        assert v.evidence["local_fit_ok"] and v.evidence["local_offset_mm"] < 10.0


@pytest.mark.parametrize("offset_mm", [-10.0, 10.0])
def test_kit_on_a_sensor_reading_10_mm_off(offset_mm, lmo, kit_base, tmp_path):
    """Depth sensors read a few millimetres off (the Kinect's offset, a ToF camera's): every depth 10 mm farther
    or nearer, the kit is still ``ok``. Along the rays an offset is no rigid motion of the scene (it scales it
    about the camera by a per cent at 1 m): the parts sit 2-8 mm off their CAD places, inside the kit's 10 mm
    tolerance. The hole puncher's local best-fit stopped short (3.8 mm / 3.0 deg, the refit read 3.6 mm more)
    and the strip it left along its side was a false ``position`` before the refit's allowed offset explained it."""
    from twinspect.core import RGBDFrame

    frame = lmo[0]
    depth = np.where(frame.depth_mm > 0, frame.depth_mm + offset_mm, 0.0).astype(np.float32)
    res, out = K.inspect_kit(kit_base, tmp_path, RGBDFrame(frame.rgb, depth, frame.intrinsics))
    assert res.pose_status == "ok", res.reason
    assert {n: v.verdict for n, v in out.items()} == dict.fromkeys(out, "ok"), \
        {n: v.evidence["reason"] for n, v in out.items()}


def test_kit_on_a_monochrome_image(lmo, kit_base, tmp_path):
    """A monochrome camera (or an image that lost its colour): hue says nothing, so no part's colour is judged
    (the yellow duck seen grey was a false ``color``, 78.5 dE); the geometry is judged as on the colour image: the
    kit is ``ok`` and an expected object where none stands is ``existence``."""
    import cv2

    from twinspect.core import RGBDFrame

    frame = lmo[0]
    grey = np.repeat(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
    mono = RGBDFrame(grey, frame.depth_mm, frame.intrinsics)
    res, out = K.inspect_kit(kit_base, tmp_path, mono)
    assert res.pose_status == "ok", res.reason
    assert {n: v.verdict for n, v in out.items()} == dict.fromkeys(out, "ok"), \
        {n: v.evidence["reason"] for n, v in out.items()}
    assert all("carries no colour" in v.evidence["color_reason"] for v in out.values())
    extra = K.free_spot_copy(kit_base, "duck", frame, tmp_path)
    _, out = K.inspect_kit(extra, tmp_path, mono)
    assert out["duck_extra"].verdict == "existence", out["duck_extra"].evidence["reason"]


def test_kit_logical_changes(lmo, kit_base, tmp_path):
    frame, _ = lmo
    plane, a, _ = K.board_axes(frame)
    cases = {}
    # existence: a copy of the duck expected on a bare spot of the board
    s = K.free_spot_copy(kit_base, "duck", frame, tmp_path)
    cases["existence"] = (s, ["duck_extra"], K.visible(s, "duck_extra", tmp_path, frame)[0])
    # position: the duck expected 20 mm (twice its tolerance) along the board from where it stands
    s = copy.deepcopy(kit_base)
    s["parts"][[p["name"] for p in s["parts"]].index("duck")] = K.shifted(K.part(s, "duck"), 20.0 * a)
    cases["position"] = (s, ["duck"], K.visible(s, "duck", tmp_path, frame)[0]
                         | K.visible(kit_base, "duck", tmp_path, frame)[0])
    # type: duck and cat expected in each other's places; as the dataset annotates a trade, the mask is where both
    # should be and where they are
    s = copy.deepcopy(kit_base)
    K.part(s, "duck")["pose"], K.part(s, "cat")["pose"] = K.part(s, "cat")["pose"], K.part(s, "duck")["pose"]
    cases["type"] = (s, ["duck", "cat"], K.visible(s, "duck", tmp_path, frame)[0]
                     | K.visible(s, "cat", tmp_path, frame)[0] | K.visible(kit_base, "duck", tmp_path, frame)[0]
                     | K.visible(kit_base, "cat", tmp_path, frame)[0])
    # colour: the duck expected blue
    s = copy.deepcopy(kit_base)
    K.part(s, "duck").update(color=[40, 80, 220], keep_mesh_colors=False)
    cases["color"] = (s, ["duck"], K.visible(s, "duck", tmp_path, frame)[0])
    results = {}
    for kind, (spec, changed, gt) in cases.items():
        res, out = results[kind] = K.inspect_kit(spec, tmp_path, frame)
        assert res.pose_status == "ok", (kind, res.reason)
        for name, v in out.items():
            assert v.verdict == (kind if name in changed else "ok"), (kind, name, v.verdict, v.evidence["reason"])
        pred = np.logical_or.reduce([out[n].mask for n in changed])
        assert _iou(pred, gt) >= 0.7, (kind, _iou(pred, gt))
    assert 15.0 < results["position"][1]["duck"].evidence["offset_mm"] < 25.0  # the measured offset
    out = results["type"][1]
    assert out["duck"].evidence["swapped_with"] == "cat" and out["cat"].evidence["swapped_with"] == "duck"


def _structural_gt(changed, base, name, kind, tmp_path, frame):
    em, ze = K.visible(changed, name, tmp_path, frame)
    rm, zr = K.visible(base, name, tmp_path, frame)
    if kind == "deformation":  # the real (unchanged) surface nearer than the changed CAD
        return (rm | em) & (zr > 0) & ((ze <= 0) | (zr < ze - 0.5))
    return (rm | em) & (ze > 0) & ((zr <= 0) | (ze < zr - 0.5))


@pytest.mark.parametrize(("edit", "size", "kind", "resolved"), [
    ("blob", 1.0, "deformation", False), ("blob", 4.0, "deformation", None), ("blob", 12.0, "deformation", True),
    ("ridge:3", 3.0, "crack", False), ("ridge:3", 10.0, "crack", False), ("ridge:12", 20.0, "crack", True)])
def test_kit_structural_changes(edit, size, kind, resolved, lmo, kit_base, tmp_path):
    """Edited CAD: blobs subtracted (the real duck shows extra material) or ridges added (the real duck lacks them).
    At 1 m the Kinect resolves ~10 mm of depth and ~5 mm of width: the 1 cm3 blob (4 px beyond 10.5 mm) and the
    3 mm ridges are below that and must not be reported; the 4 cm3 blob, where the duck's surface falls away to its
    outline, deviates beyond the threshold on about 24 px, most of them in the edge band of its own walls, and is
    not found yet (``resolved=None``: found or not, never another defect); a 12 cm3 blob and a 12 mm x 20 mm ridge
    are found."""
    frame, _ = lmo
    spec = K.mesh_edit(edit, size, kit_base, "duck", 9, tmp_path, frame)
    res, out = K.inspect_kit(spec, tmp_path, frame)
    assert res.pose_status == "ok"
    assert all(v.verdict == "ok" for n, v in out.items() if n != "duck")
    duck = out["duck"]
    lim = duck.evidence["limits"]
    assert lim["depth_mm"] > 6.0 and lim["crack_width_mm"] > 4.0  # the limits say what the frame resolves
    if resolved:
        gt = _structural_gt(spec, kit_base, "duck", kind, tmp_path, frame)
        assert duck.verdict == kind, duck.evidence["reason"]
        assert _iou(duck.mask, gt) >= 0.4
    else:
        allowed = ("ok", "unknown") if resolved is False else ("ok", "unknown", kind)
        assert duck.verdict in allowed, duck.evidence["reason"]
