"""The live station page in headless Chromium: a new frame's verdict shows within 1 s of its answer, no reload."""

import json
import shutil
import time
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(__file__).resolve().parents[2] / "build" / "test-artifacts"
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run", "--disable-quic"]


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (scripts/setup.sh installs it)")
def test_live_page_shows_each_new_verdict_within_a_second(service, station_data):
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    views = station_data["views"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1280, "height": 1000})
        problems = []
        page.on("pageerror", lambda e: problems.append(f"pageerror: {e}"))
        page.on("console", lambda m: problems.append(f"{m.type}: {m.text}") if m.type == "error" else None)
        page.goto(f"http://127.0.0.1:{service.port}/")
        page.wait_for_selector("#link.up", timeout=10_000)  # the event stream is open
        page.evaluate("window.loads = (window.loads || 0) + 1")
        client = service.client()
        delays = []
        try:
            for k, (fid, view, fields) in enumerate([("page-1", views[0], {"pose": views[0]["pose"]}),
                                                     ("page-2", views[1], {"pose": views[1]["pose"]})]):
                status, _, answer = client.post_frame(view["rgb"], view["depth"], frame_id=fid, **fields)
                answered = time.time()
                assert status == 200, answer
                page.wait_for_function("id => document.querySelector('#frame')?.dataset.frame === id", arg=fid,
                                       timeout=1000)  # within 1 s of the answer
                shown = page.evaluate("window.twinspectShown")
                delays.append(shown["at"] / 1000 - answered)
                assert shown["id"] == fid and shown["banner"] == answer["banner"] == "FAIL"
                assert page.locator(".banner").first.get_attribute("data-banner") == "FAIL"
                rows = page.locator("#verdicts tr")
                assert rows.count() == 14  # header + 13 parts
                assert rows.nth(1).locator("td").nth(0).inner_text() == "coil_04"  # the defect first
                words = rows.nth(1).locator("td.words").inner_text()
                assert words.startswith("coil_04 ") and "=" not in words
                assert page.locator("#recent .recent-item").count() >= k + 1
        finally:
            client.close()
        page.wait_for_function("() => { const i = document.getElementById('overlay'); "
                               "return i && i.complete && i.naturalWidth > 0; }", timeout=20_000)
        page.wait_for_function("() => Array.from(document.querySelectorAll('figure.crop img'))"
                               ".every(i => i.complete && i.naturalWidth > 0)", timeout=20_000)
        assert page.evaluate("window.loads") == 1  # updated in place, never reloaded
        page.screenshot(path=str(ARTIFACTS / "station_page.png"), full_page=True)
        browser.close()
    (ARTIFACTS / "station_page_delays.json").write_text(json.dumps({"answer_to_page_s": delays}))
    assert not problems, problems
    assert max(delays) < 1.0, delays
