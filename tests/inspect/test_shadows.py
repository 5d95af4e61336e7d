"""Cast shadows and the colour rule: the frame's light fitted from the twin, a part in another part's shadow judged
``ok``, and a repaint of that same part still found."""

from __future__ import annotations

import numpy as np
import pytest

from twinspect.cad.model import Part, TwinModel

AMBIENT, DIFFUSE = 0.3, 0.8
SHADED = 2  # the block beside the wall, in its shadow


def _box(size, centre, tilt_deg=0.0):
    """A box of ``size`` (mm) at ``centre``, turned by ``tilt_deg`` about the y axis (its top towards +x)."""
    import trimesh

    m = trimesh.creation.box(extents=size)
    t = np.deg2rad(tilt_deg)
    turn = np.array([[np.cos(t), 0.0, np.sin(t)], [0.0, 1.0, 0.0], [-np.sin(t), 0.0, np.cos(t)]])
    return np.asarray(m.vertices) @ turn.T + np.asarray(centre, float), np.asarray(m.faces)


def _assembly(block_colour=(200, 180, 60), extra=()) -> TwinModel:
    """A plate, a wall across it, a block in the wall's shadow and three blocks in the open (and ``extra`` parts:
    name, size, centre, colour and optionally a tilt, :func:`_box`)."""
    specs = [("plate", (300, 300, 10), (0, 0, -5), (150, 150, 155)),
             ("wall", (20, 220, 60), (0, 0, 30), (60, 120, 200)),
             ("block", (28, 40, 20), (-26, 0, 10), block_colour),
             ("b1", (40, 40, 20), (90, 90, 10), (200, 60, 60)),
             ("b2", (40, 40, 20), (90, -90, 10), (70, 170, 80)),
             ("b3", (40, 40, 20), (-100, -100, 10), (220, 220, 215)), *extra]
    parts = []
    for i, (name, size, centre, colour, *tilt) in enumerate(specs):
        v, f = _box(size, centre, *tilt)
        parts.append((Part(i, name, name, colour), v, f, np.tile(np.array(colour, np.uint8), (len(v), 1))))
    return TwinModel.merge(parts, "shadow_rig")


def _light_world(elevation_deg=55.0):
    el, az = np.deg2rad(elevation_deg), 0.0  # from +x: the wall shadows the block on its -x side
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def _frame(model: TwinModel, seed: int = 0, elevation_deg: float = 55.0):
    """The twin lit by one directional light with cast shadows (ray cast independently of the library's
    caster) plus ambient, in sRGB values; returns the frame, the pose, the light in the camera frame and the
    true shadow map."""
    import open3d as o3d

    from twinspect.compare.shading import surface_normals
    from twinspect.core import RGBDFrame
    from twinspect.core.camera import CameraIntrinsics
    from twinspect.core.geometry import backproject_pixels
    from twinspect.render import create_renderer
    from twinspect.synth.camera import look_at

    intr = CameraIntrinsics(572.4, 573.6, 320.0, 240.0, 640, 480)
    pose = look_at((-260.0, -120.0, 560.0), (0.0, 0.0, 20.0))
    with create_renderer(model) as r:
        render = r.render(pose, intr)
    normals = surface_normals(render.depth_mm, intr)
    light_world = _light_world(elevation_deg)
    light_cam = pose.R @ light_world
    ys, xs = np.nonzero(render.mask)
    pts = backproject_pixels(render.depth_mm, intr, ys, xs)
    world = (pts - pose.t_mm) @ pose.R  # camera to world
    n_cam = np.nan_to_num(normals[ys, xs])
    n_world = n_cam @ pose.R
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(model.vertices_mm.astype(np.float32)),
                        o3d.core.Tensor(model.faces.astype(np.uint32)))
    rays = np.c_[world + 0.5 * n_world, np.broadcast_to(light_world, world.shape)].astype(np.float32)
    hit = scene.test_occlusions(o3d.core.Tensor(rays)).numpy().astype(bool)
    ndl = np.clip(n_cam @ light_cam, 0.0, None)
    shade = AMBIENT + DIFFUSE * ndl * ~hit
    rng = np.random.default_rng(seed)
    rgb = np.full(render.rgb.shape, 30.0)
    rgb[ys, xs] = render.rgb[ys, xs] * shade[:, None]
    rgb = np.clip(np.rint(rgb + rng.normal(0, 1.5, rgb.shape)), 0, 255).astype(np.uint8)
    depth = np.where(render.mask, render.depth_mm + rng.normal(0, 0.2, render.depth_mm.shape), 0).astype(np.float32)
    shadow = np.zeros(render.mask.shape, bool)
    shadow[ys, xs] = hit | (n_cam @ light_cam <= 0)
    return RGBDFrame(rgb, depth, intr), pose, light_cam, shadow, render


@pytest.fixture(scope="module")
def rig():
    model = _assembly()
    return (model, *_frame(model))


def test_the_frame_light_and_its_shadows_are_recovered(rig):
    from twinspect.compare.light import ShadowCaster, fit_light, shading_ratio
    from twinspect.compare.shading import surface_normals, to_space
    from twinspect.core.geometry import backproject_pixels

    model, frame, pose, light_cam, shadow, render = rig
    normals = surface_normals(render.depth_mm, frame.intrinsics)
    ok = render.mask & np.all(np.isfinite(normals), axis=-1)
    ys, xs = np.nonzero(ok)
    ratio = shading_ratio(to_space(frame.rgb[ys, xs], "srgb"), to_space(render.rgb[ys, xs], "srgb"))
    fin = np.isfinite(ratio)
    ys, xs, ratio = ys[fin], xs[fin], ratio[fin]
    caster = ShadowCaster(model)
    fit = fit_light(ratio, normals[ys, xs], backproject_pixels(render.depth_mm, frame.intrinsics, ys, xs),
                    lambda p, d: caster.occluded(p, d, pose))
    assert fit is not None and fit.shows_shadows()
    angle = np.degrees(np.arccos(np.clip(fit.direction @ light_cam, -1, 1)))
    assert angle < 8.0, angle
    assert fit.shadow_level == pytest.approx(AMBIENT, rel=0.1)
    assert fit.ambient == pytest.approx(AMBIENT, rel=0.1)
    agree = np.mean(fit.shadowed == shadow[ys, xs])
    assert agree > 0.97, agree
    # the block beside the wall is in its shadow: the rig does what the colour test below needs
    assert shadow[render.part_id == SHADED].mean() > 0.9


def test_a_part_in_shadow_is_ok_and_a_repaint_there_is_still_found(rig):
    from twinspect.compare.light import ShadowCaster
    from twinspect.inspect.verdicts import judge_parts

    model, frame, pose, _, _, render = rig
    caster = ShadowCaster(model)

    def occluder(p, d):
        return caster.occluded(p, d, pose)

    blind = judge_parts(render, frame, model)
    assert blind[SHADED].verdict == "color"  # without shadow reasoning the shaded block reads repainted
    seen = judge_parts(render, frame, model, occluder=occluder)
    assert [v.verdict for v in seen] == ["ok"] * len(model.parts)
    ev = seen[SHADED].evidence
    # told by its few lit pixels (the frame measured again on its lit pixels), or as its own colour in shadow
    assert ev.get("color_on_lit_pixels") or "in shadow" in ev.get("color_reason", ""), dict(ev)
    assert ev["frame_light"]["shadow_level"] == pytest.approx(AMBIENT, rel=0.1)
    # the same block painted dark blue (and in the same shadow): a colour defect all the same
    painted = _assembly(block_colour=(40, 50, 160))
    frame2 = _frame(painted)[0]
    out = judge_parts(render, frame2, model, occluder=occluder)
    assert out[SHADED].verdict == "color"
    assert [v.verdict for i, v in enumerate(out) if i != SHADED] == ["ok"] * (len(model.parts) - 1)


def test_without_shadows_in_the_frame_a_darker_repaint_is_not_excused():
    """Diffuse light (no shadows anywhere): the block painted a dark shade of its own colour, as dark as the
    shadow made it above, is a colour defect; the frame's light is not fitted into an excuse."""
    from twinspect.compare.light import ShadowCaster
    from twinspect.core import RGBDFrame
    from twinspect.inspect.verdicts import judge_parts
    from twinspect.render import create_renderer

    model = _assembly()
    lit, pose, _, _, render = _frame(model)
    dark = _assembly(block_colour=(70, 63, 21))  # the yellow block at the shadow's 0.35
    with create_renderer(dark) as r:
        seen = r.render(pose, lit.intrinsics)
    rng = np.random.default_rng(1)
    rgb = np.where(seen.mask[..., None], seen.rgb * 0.8, 30.0) + rng.normal(0, 1.5, seen.rgb.shape)
    frame = RGBDFrame(np.clip(np.rint(rgb), 0, 255).astype(np.uint8),
                      np.where(seen.mask, seen.depth_mm, 0).astype(np.float32), lit.intrinsics)
    caster = ShadowCaster(model)
    out = judge_parts(render, frame, model, occluder=lambda p, d: caster.occluded(p, d, pose))
    assert out[SHADED].verdict == "color"
    assert "shadow" not in out[SHADED].evidence
    assert [v.verdict for i, v in enumerate(out) if i != SHADED] == ["ok"] * (len(model.parts) - 1)




def test_a_part_half_in_shadow_is_its_own_colour_on_each_half():
    """30 pixels of a red bearing, 15 lit and 15 in shadow: their median lies between the lit and the shadow
    level (22.8 ΔE off at the lit level on the shaft line), too few lit pixels to judge them alone; each half at
    its own level is the bearing's red. A repaint fails on the lit half whatever the other does."""
    from types import SimpleNamespace

    from twinspect.compare.light import LightFit
    from twinspect.compare.shading import ShadingFit, shading_delta_e, to_space
    from twinspect.core.stats import median_columns
    from twinspect.inspect.config import VerdictConfig
    from twinspect.inspect.shadows import shadow_delta_e

    albedo_rgb = np.array([150, 40, 40], np.uint8)
    gain = np.array([0.97, 0.97, 0.97])
    fit = ShadingFit(gain, 0.0, np.ones(1), 0.01, "srgb")
    light = LightFit(np.array([0.0, 0.0, -1.0]), 0.29, 0.7, 0.29, 0.97, 2000, 3000, np.zeros(1, bool))

    def case(colour):
        render = np.tile(albedo_rgb, (1, 30, 1))
        frame = np.empty((1, 30, 3), np.uint8)
        frame[0, :15] = np.clip(np.rint(np.array(colour) * 0.97), 0, 255)
        frame[0, 15:] = np.clip(np.rint(np.array(colour) * 0.29), 0, 255)
        st = SimpleNamespace(frame=SimpleNamespace(rgb=frame), render=SimpleNamespace(rgb=render),
                             cfg=VerdictConfig())
        values = to_space(frame.reshape(-1, 3), "srgb")
        observed = median_columns(values)
        own = float(shading_delta_e(fit, observed, np.zeros(3, bool), to_space(albedo_rgb[None], "srgb"))[0])
        de, figures = shadow_delta_e(st, fit, light, np.ones((1, 30), bool), to_space(albedo_rgb[None], "srgb")[0],
                                     np.zeros(3, bool), observed)
        return own, de, figures

    own, de, figures = case((150, 40, 40))
    assert own > 20.0 and figures["lit_px"] == 15 and figures["delta_e_in_shadow"] > 20.0
    assert de == pytest.approx(figures["delta_e_split"], abs=1e-3) and de < 3.0
    _, de, figures = case((60, 150, 160))  # repainted teal, half in the same shadow
    assert de > 40.0


def test_a_dark_part_repainted_light_and_in_shadow_is_a_colour_defect():
    """A dark bolt-like block in the wall's shadow painted olive: in shadow it shows close to its own dark grey
    (within the colour tolerance at the lit level), but the light puts it in shadow and there its own colour would
    be far darker: ``color``. Unpainted, in the same shadow, it is ``ok``."""
    from twinspect.compare.light import ShadowCaster
    from twinspect.inspect.verdicts import judge_parts

    def rig(colour):
        return _assembly(extra=[("dark", (24, 24, 16), (-30, 70, 8), colour)])

    model = rig((38, 38, 42))
    frame, pose, _, shadow, render = _frame(model)
    dark = len(model.parts) - 1
    assert shadow[render.part_id == dark].mean() > 0.9  # the rig does what the test needs
    caster = ShadowCaster(model)

    def occluder(p, d):
        return caster.occluded(p, d, pose)

    assert [v.verdict for v in judge_parts(render, frame, model, occluder=occluder)] == ["ok"] * len(model.parts)
    painted = _frame(rig((110, 110, 55)))[0]
    out = judge_parts(render, painted, model, occluder=occluder)
    v = out[dark]
    assert v.evidence["delta_e_own"] <= v.evidence["color_tolerance_delta_e"]  # lit, it would pass
    assert v.verdict == "color", dict(v.evidence)
    assert v.evidence["shadow"]["in_shadow"] > 0.9 and "in the frame's shadow" in v.evidence["reason"]
    assert [w.verdict for i, w in enumerate(out) if i != dark] == ["ok"] * (len(model.parts) - 1)
    # brighter than its shadow allows but in its own hue (a highlight, light bounced off a neighbour): ok
    from twinspect.core import RGBDFrame

    glare = frame.rgb.astype(np.float64)
    on = render.part_id == dark
    glare[on] = np.clip(glare[on] * 6.0, 0, 255)
    lit = RGBDFrame(np.rint(glare).astype(np.uint8), frame.depth_mm, frame.intrinsics)
    out = judge_parts(render, lit, model, occluder=occluder)
    assert out[dark].verdict == "ok", dict(out[dark].evidence)
    assert out[dark].evidence["shadow"]["delta_e_in_shadow"] > out[dark].evidence["color_tolerance_delta_e"]


@pytest.mark.parametrize("x_mm", [-36.0, -38.0])
def test_a_dark_part_repainted_and_mostly_in_shadow_is_found_on_its_lit_side(x_mm):
    """The olive bolt-like block straddling the wall's shadow edge, a third of it lit: the median of all of it
    is the shadow's, as dark as its own dark grey lit (within the tolerance), and the light puts too little of it
    in shadow to judge it at the shadow level; its lit side, judged alone at the lit level, is not its colour.
    Unpainted, across the same edge, it is ``ok``."""
    from twinspect.compare.light import ShadowCaster
    from twinspect.inspect.verdicts import judge_parts

    def rig(colour):
        return _assembly(extra=[("dark", (24, 24, 16), (x_mm, 70, 8), colour)])

    model = rig((38, 38, 42))
    frame, pose, _, shadow, render = _frame(model)
    dark = len(model.parts) - 1
    share = shadow[render.part_id == dark].mean()
    assert 0.45 < share < 0.8, share  # the rig does what the test needs: mostly, not all, in shadow
    caster = ShadowCaster(model)

    def occluder(p, d):
        return caster.occluded(p, d, pose)

    assert [v.verdict for v in judge_parts(render, frame, model, occluder=occluder)] == ["ok"] * len(model.parts)
    out = judge_parts(render, _frame(rig((110, 110, 55)))[0], model, occluder=occluder)
    v = out[dark]
    assert v.verdict == "color", dict(v.evidence)
    assert "lit side" in v.evidence["reason"], v.evidence["reason"]
    assert v.evidence["shadow"]["delta_e_lit_side"] > v.evidence["color_tolerance_delta_e"]
    assert [w.verdict for i, w in enumerate(out) if i != dark] == ["ok"] * (len(model.parts) - 1)


def test_a_part_facing_a_low_light_more_squarely_is_its_own_colour():
    """A grey block tilted 14 deg towards a low light (8 deg over the plate) takes 1.45 times the light of the
    co-facing surfaces the shading is fitted on: its lit colour reads over 20 ΔE too bright (a false ``color``,
    as a bottle's side on the LM-O tray). The fitted light predicts its share from its facing: ``ok``. Painted
    blue or red, it is still ``color``."""
    from twinspect.compare.light import ShadowCaster
    from twinspect.inspect.verdicts import judge_parts

    def rig(colour):
        return _assembly(extra=[("tilted", (50, 50, 20), (40, -150, 20), colour, 14.0)])

    model = rig((140, 140, 145))
    frame, pose, _, _, render = _frame(model, elevation_deg=8.0)
    tilted = len(model.parts) - 1
    caster = ShadowCaster(model)

    def occluder(p, d):
        return caster.occluded(p, d, pose)

    seen = judge_parts(render, frame, model, occluder=occluder)
    assert [v.verdict for v in seen] == ["ok"] * len(model.parts), [(v.part_name, v.verdict) for v in seen]
    ev = seen[tilted].evidence
    # lit as the co-facing surfaces are, it is too bright: the rig does what the test needs
    assert ev["shadow"]["delta_e_lit"] > ev["color_tolerance_delta_e"], dict(ev)
    assert "faces the frame's light" in ev["color_reason"], dict(ev)
    assert ev["shadow"]["facing_scale"] > 1.3 and ev["shadow"]["delta_e_facing"] < 5.0
    for colour in ((60, 90, 200), (170, 50, 50)):
        out = judge_parts(render, _frame(rig(colour), elevation_deg=8.0)[0], model, occluder=occluder)
        assert out[tilted].verdict == "color", (colour, dict(out[tilted].evidence))
        assert [w.verdict for i, w in enumerate(out) if i != tilted] == ["ok"] * (len(model.parts) - 1)
