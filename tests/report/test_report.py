"""End to end: a small dataset -> inspect -> evaluate -> HTML report, opened in headless Chromium."""

import shutil
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARTIFACTS = Path(__file__).resolve().parents[2] / "build" / "test-artifacts"


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    from twinspect.bench.render import bench_render, plot_render_bench
    from twinspect.cad import load_assembly
    from twinspect.evaluate.defects import evaluate_dataset
    from twinspect.inspect import Inspector
    from twinspect.inspect.dataset import inspect_dataset
    from twinspect.report import build_report
    from twinspect.synth import SynthConfig, generate_dataset

    root = tmp_path_factory.mktemp("e2e")
    ds, pred = root / "dataset", root / "pred"
    generate_dataset(ds, SynthConfig(preset="small", seed=5, waypoints=2), scene_ids=[4, 8])
    with Inspector(load_assembly(ds / "models" / "assembly.json")) as ins:
        info = inspect_dataset(ds, pred, ins, images=True)
        assert info["inspected"] == 2
        again = inspect_dataset(ds, pred, ins, images=True)  # resume: nothing left to do
        assert again["skipped"] == 2 and again["inspected"] == 0
    evaluation = evaluate_dataset(ds, pred)
    bench = bench_render(frames=2, sizes=[(320, 240)])
    plot_render_bench(bench, root / "bench.png")
    index = build_report(ds, pred, evaluation, root / "report", bench_plot=root / "bench.png")
    return index, evaluation


@pytest.mark.slow
def test_evaluation_numbers(report):
    _, ev = report
    assert ev["n_frames"] == 4 and ev["n_scenes"] == 2
    assert ev["pose"]["failed"] == 0
    assert ev["mean_iou"]["existence"]["mean_iou"] > 0.5
    assert set(ev["resolvable"]) >= {"mean_iou", "verdicts", "views_below_limit"}
    assert ev["defect_free_frames_with_false_defect"] == 0.0


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (scripts/setup.sh installs it)")
def test_report_renders_in_headless_chromium(report):
    from playwright.sync_api import sync_playwright

    index, _ = report
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    args = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
            "--disable-sync", "--no-first-run", "--disable-quic"]
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=args)
        page = browser.new_page(viewport={"width": 1200, "height": 900})
        problems = []
        page.on("console", lambda m: problems.append(f"{m.type}: {m.text}") if m.type in ("error", "warning") else None)
        page.on("pageerror", lambda e: problems.append(f"pageerror: {e}"))
        page.on("requestfailed", lambda r: problems.append(f"failed: {r.url}"))
        page.goto(index.as_uri())
        assert page.locator("#summary-table tr").count() == 7  # header + six categories
        banners = page.locator("#scenes .banner")
        assert banners.count() == 2  # one per scene, views combined
        assert set(banners.evaluate_all("bs => bs.map(b => b.dataset.banner)")) <= {"PASS", "FAIL", "CANNOT TELL"}
        assert page.evaluate("Array.from(document.images).every(i => i.complete && i.naturalWidth > 0)")
        page.screenshot(path=str(ARTIFACTS / "report_index.png"), full_page=True)
        frame_links = page.locator("#frames a")
        assert frame_links.count() == 4
        frame_links.first.click()
        page.wait_for_load_state("load")
        n_images, n_crops = page.evaluate("document.images.length"), page.locator("figure.crop").count()
        assert n_images == 5 + n_crops, n_images  # rgb, render, depth + colour heatmaps, overlay, defect crops
        assert page.evaluate("Array.from(document.images).every(i => i.complete && i.naturalWidth > 0)")
        assert page.locator("#verdicts tr").count() == 14  # header + 13 parts
        words = page.locator("#verdicts td.words").all_inner_texts()
        assert all("=" not in w for w in words), words  # evidence in words, not a key=value dump
        verdicts = page.locator("#verdicts tr td:nth-child(3)").all_inner_texts()
        n_defects = sum(v not in ("ok", "unknown") for v in verdicts)
        assert verdicts[:n_defects] == [v for v in verdicts if v not in ("ok", "unknown")]  # defects first
        assert n_crops == n_defects and page.locator(".banner").count() == 1
        expect = "FAIL" if n_defects else ("CANNOT TELL" if "unknown" in verdicts else "PASS")
        assert page.locator(".banner").get_attribute("data-banner") == expect
        page.screenshot(path=str(ARTIFACTS / "report_frame.png"), full_page=True)
        browser.close()
    assert not problems, problems
