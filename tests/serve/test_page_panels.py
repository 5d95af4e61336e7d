"""The live page's panels: a scene's views combined into one part, frames without a scene on their own."""

from twinspect.serve.page import recent_parts, render_panels


def _rec(fid, scene, verdict, t="2026-01-01T10:00:00+00:00"):
    v = [{"part_index": 0, "part_name": "coil_00", "part_type": "c", "verdict": verdict, "score": 0.9,
          "evidence": {"far_fraction": 0.9} if verdict == "existence" else {"valid_px": 100}},
         {"part_index": 1, "part_name": "coil_01", "part_type": "c", "verdict": "ok", "score": 1.0,
          "evidence": {"valid_px": 100}}]
    return {"id": fid, "scene": scene, "verdicts": v, "received_at": t, "banner": "?", "links": {}}


def test_recent_parts_combine_the_views_of_a_scene():
    newest_first = [_rec("f4", None, "ok"), _rec("f3", "s2", "ok"), _rec("f2", "s2", "existence"),
                    _rec("f1", "s1", "ok")]
    items = recent_parts(newest_first, 2)
    assert [(i["label"], i["views"], i["banner"]["text"]) for i in items] == [("frame f4", 1, "PASS"),
                                                                              ("scene s2", 2, "FAIL")]
    assert items[1]["defects"] == ["coil_00 is missing: the surface behind it shows on 90 % of its place"]


def test_panels_render_the_banner_and_the_table_defects_first():
    panels = render_panels(_rec("f2", "s2", "existence"), [_rec("f2", "s2", "existence")], 5)
    latest = panels["latest"]
    assert 'data-frame="f2"' in latest and 'data-banner="FAIL"' in latest
    assert latest.index("coil_00 is missing") < latest.index("coil_01 is as the twin")
    assert "Last 5 parts" in panels["recent"]
    assert "No frame yet" in render_panels(None, [], 5)["latest"]
