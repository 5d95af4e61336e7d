"""inspect --dataset resumes from its run manifest: broken or stale results are redone, another dataset's output
is refused, temp files of a killed run are removed, SIGINT / SIGTERM stop cleanly between scenes (exit 130)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import twinspect
from twinspect.cad import load_assembly
from twinspect.cli import main
from twinspect.inspect import Inspector
from twinspect.inspect.dataset import inspect_dataset
from twinspect.inspect.stopping import RunInterrupted
from twinspect.io.atomic import OutputError


@pytest.fixture(scope="module")
def inspector(small_inspected):
    ds, _ = small_inspected
    with Inspector(load_assembly(ds / "models" / "assembly.json")) as ins:
        yield ins


@pytest.fixture
def work(small_inspected, tmp_path):
    ds, pred = small_inspected
    shutil.copytree(ds, tmp_path / "ds")
    shutil.copytree(pred, tmp_path / "out")
    return tmp_path / "ds", tmp_path / "out"


def _units(out):
    return sorted(json.loads((out / "manifest.json").read_text())["units"])


def _without_timings(path):
    d = json.loads(path.read_text())
    d.pop("timings_ms")
    d.pop("peak_rss_mb")
    return d


def test_finished_run_is_skipped_and_broken_results_redone(work, inspector):
    ds, out = work
    assert inspect_dataset(ds, out, inspector, images=False)["skipped"] == 2
    res = out / "scenes" / "000004" / "results" / "000001.json"
    before = _without_timings(res)
    res.write_bytes(b"")  # a 0-byte result counted as done before
    info = inspect_dataset(ds, out, inspector, images=False)
    assert (info["inspected"], info["skipped"], info["frames_inspected"]) == (1, 1, 2)
    assert _without_timings(res) == before
    (out / "scenes" / "000008" / "defects.json").write_text('{"images": []}')  # corrupt (checksum)
    assert inspect_dataset(ds, out, inspector, images=False)["inspected"] == 1


def test_images_follow_the_settings(work, inspector):
    ds, out = work
    images = out / "scenes" / "000004" / "images"
    assert not images.exists()
    info = inspect_dataset(ds, out, inspector, images=True)  # --no-images before: redone with images
    assert info["inspected"] == 2 and len(list(images.glob("*_overlay.png"))) == 2
    inspect_dataset(ds, out, inspector, images=False)
    assert not images.exists()  # the images of the earlier settings are gone, not left stale


def test_output_of_another_dataset_is_refused(work, inspector, tmp_path):
    ds, out = work
    other = tmp_path / "other"
    shutil.copytree(ds, other)
    info = json.loads((other / "dataset_info.json").read_text())
    (other / "dataset_info.json").write_text(json.dumps({**info, "seed": 99}))
    for resume in (True, False):
        with pytest.raises(OutputError, match=r"holds the output of another dataset .*choose another output folder"):
            inspect_dataset(other, out, inspector, images=False, resume=resume)
    changed = ds / "scenes" / "000008" / "scene_gt.json"  # a changed scene of the same dataset is redone
    changed.write_text(changed.read_text() + " ")
    assert inspect_dataset(ds, out, inspector, images=False)["inspected"] == 1


def test_stale_temp_files_are_removed_at_start(work, inspector):
    ds, out = work
    stale = [out / ".manifest.json.ab12.tmp", out / "scenes" / "000004" / "results" / ".000000.json.x.tmp"]
    for p in stale:
        p.write_bytes(b"half written")
    assert inspect_dataset(ds, out, inspector, images=False)["removed_temp_files"] == 2
    assert not any(p.exists() for p in stale) and not list(out.rglob("*.tmp"))


def test_sigint_stops_between_scenes(work, inspector):
    ds, out = work
    shutil.rmtree(out)

    def progress(label, done, total):
        if done == 1:
            os.kill(os.getpid(), signal.SIGINT)

    before = signal.getsignal(signal.SIGINT)
    if before in (signal.SIG_IGN, None):  # run in the background by a shell: make Ctrl-C the usual one here
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(RunInterrupted, match=r"stopped by SIGINT after 1 of 2 scenes .*run the same command "
                           "again") as info:
            inspect_dataset(ds, out, inspector, images=False, progress=progress)
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handlers given back
    finally:
        signal.signal(signal.SIGINT, before if before is not None else signal.SIG_DFL)
    assert info.value.exit_code == 130
    assert _units(out) == ["000004"] and not list(out.rglob("*.tmp"))
    assert not (out / "scenes" / "000008").exists()
    assert inspect_dataset(ds, out, inspector, images=False)["inspected"] == 1


def test_signal_during_a_scene_finishes_it_first(work, inspector):
    ds, out = work
    shutil.rmtree(out)

    class Interrupting:
        def __init__(self, ins):
            self.ins = ins

        def __getattr__(self, name):
            return getattr(self.ins, name)

        def iter_views(self, frames, w2c):
            os.kill(os.getpid(), signal.SIGTERM)  # mid-scene, while its images are being written
            yield from self.ins.iter_views(frames, w2c)

    with pytest.raises(RunInterrupted, match="stopped by SIGTERM after 1 of 2"):
        inspect_dataset(ds, out, Interrupting(inspector), images=True)
    assert _units(out) == ["000004"]
    assert len(list((out / "scenes" / "000004" / "images").glob("*.png"))) == 10


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_signal_is_one_line_exit_130(work, sig):
    ds, out = work
    shutil.rmtree(out)
    for name in ("000001", "000002"):  # four scenes: the signal comes before the last
        shutil.copytree(ds / "scenes" / "000004", ds / "scenes" / name)
    cmd = [sys.executable, "-c", "import sys; from twinspect.cli import main; sys.exit(main())", "inspect",
           "--dataset", str(ds), "--out", str(out), "-q"]
    src = str(Path(twinspect.__file__).parents[1])  # the code under test, also in the child
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None and not (out / "manifest.json").is_file():
        time.sleep(0.05)
    assert proc.poll() is None, proc.communicate()[1]
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    if len(_units(out)) == 4:
        pytest.skip("the run finished before the signal came")
    assert proc.returncode == 130, err
    assert err.strip().count("\n") == 0 and f"stopped by {sig.name}" in err and "Traceback" not in err
    assert not list(out.rglob("*.tmp"))
    assert main(["inspect", "--dataset", str(ds), "--out", str(out), "-q"]) == 0
    assert _units(out) == ["000001", "000002", "000004", "000008"]
