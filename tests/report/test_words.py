"""Verdicts in words (shared by the report and the station page): banner, order, sentences, views combined."""

from twinspect.report.words import (
    CANNOT_TELL,
    FAIL,
    PASS,
    banner,
    banner_view,
    combine_views,
    defect_summary,
    evidence_words,
    ordered,
    part_rows,
)


def _v(i, name, verdict, score=1.0, **ev):
    return {"part_index": i, "part_name": name, "part_type": "coil", "verdict": verdict, "score": score,
            "evidence": ev}


def test_local_fit_sentence_is_the_issue_example():
    v = _v(8, "coil_08", "position", 0.9, local_fit_ok=True, local_offset_mm=6.5, local_rotation_deg=0.4,
           tolerance_mm=2.0, tolerance_deg=3.0, offset_mm=6.5, rotation_deg=0.4, reason="coil_08 is ...")
    assert evidence_words(v) == "coil_08 is 6.5 mm from its place (tolerance 2 mm)"
    turned = _v(8, "coil_08", "position", 0.9, local_fit_ok=True, local_offset_mm=0.5, local_rotation_deg=7.0,
                tolerance_mm=2.0, tolerance_deg=3.0, offset_mm=0.5, rotation_deg=7.0)
    assert evidence_words(turned) == "coil_08 is 0.5 mm from its place (tolerance 2 mm), turned 7.0° (tolerance 3°)"


def test_every_verdict_has_a_sentence_without_key_value_pairs():
    cases = [
        _v(1, "coil_00", "existence", far_fraction=0.97),
        _v(2, "coil_01", "position", offset_mm=4.2, far_fraction=0.3, nearer_owned_px=80),
        _v(3, "coil_02", "position", offset_mm=-2.1, reason="farther by 2.1 mm only (relief 12.0 mm): sits lower"),
        _v(4, "coil_03", "type", swapped_with="coil_04", best_match_part="coil_04", delta_e_best_match=2.0,
           delta_e_own=30.0),
        _v(5, "coil_04", "type", swapped_with="coil_03", agreement_swapped=0.93, agreement_own=0.41),
        _v(6, "coil_05", "color", observed_color_rgb=[10, 200, 10], expected_color_rgb=[200, 10, 10],
           delta_e_own=40.0, color_tolerance_delta_e=9.0),
        _v(7, "coil_06", "deformation", volume_cm3=0.42, height_mm=3.1),
        _v(8, "coil_07", "crack", depth_mm=2.5, width_mm=1.2),
        _v(9, "coil_08", "unknown", 0.0, reason="12 judged pixels in view"),
        _v(10, "coil_09", "ok", 0.98, valid_px=600),
    ]
    words = [evidence_words(v) for v in cases]
    assert words[0] == "coil_00 is missing: the surface behind it shows on 97 % of its place"
    assert "sits 2.1 mm lower" in words[2]
    assert "looks like coil_04" in words[3] and "swapped" in words[3]
    assert "coil_03's shape" in words[4] and "93 %" in words[4]
    assert "RGB (10, 200, 10) instead of (200, 10, 10)" in words[5]
    assert words[6] == "coil_06 has extra material: 0.42 cm³, standing up to 3.1 mm out"
    assert words[7] == "coil_07 has missing material (a crack): 2.5 mm deep, 1.2 mm wide"
    assert words[8] == "coil_08 cannot be judged: 12 judged pixels in view"
    assert words[9] == "coil_09 is as the twin: depth agrees on 98 % of its 600 visible pixels"
    slot = evidence_words(_v(8, "coil_07", "crack", depth_mm=9.0, width_mm=2.1, lost_depth_px=60))
    assert slot == ("coil_07 has missing material (a crack): 9.0 mm deep, 2.1 mm wide (too deep and narrow for the "
                    "sensor to see into)")
    assert all("=" not in w and w.startswith(c["part_name"]) for w, c in zip(words, cases, strict=True))


def test_banner_and_order():
    ok, bad, unk = _v(0, "a", "ok", 0.99), _v(1, "b", "crack", 0.7, depth_mm=3, width_mm=1), _v(2, "c", "unknown", 0)
    assert banner([ok]) == PASS and banner([ok, unk]) == CANNOT_TELL and banner([ok, unk, bad]) == FAIL
    assert banner([]) == CANNOT_TELL
    assert [v["part_name"] for v in ordered([ok, unk, bad])] == ["b", "c", "a"]
    assert [r["part_name"] for r in part_rows([ok, unk, bad])] == ["b", "c", "a"]
    view = banner_view([ok, bad])
    assert view == {"text": FAIL, "css": "fail", "line": "1 defect: b crack"}
    assert banner_view([ok, unk])["line"] == "1 of 2 parts could not be judged"
    assert defect_summary([ok]) == ""


def test_views_combined_per_part():
    v0 = [_v(0, "a", "ok", 0.9), _v(1, "b", "unknown", 0.0)]
    v1 = [_v(0, "a", "existence", 0.8, far_fraction=0.9), _v(1, "b", "ok", 0.95)]
    combined = combine_views([v0, v1])
    assert [(v["part_name"], v["verdict"], v["view"]) for v in combined] == [("a", "existence", 1), ("b", "ok", 1)]
    assert banner(combined) == FAIL
    assert banner(combine_views([[_v(0, "a", "unknown", 0)], [_v(0, "a", "unknown", 0)]])) == CANNOT_TELL
