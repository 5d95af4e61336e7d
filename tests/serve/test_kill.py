"""SIGKILL the service while clients post: every answered frame is in the store after a restart, the others can be
sent again, and no frame id is stored twice."""

import http.client
import json
import sqlite3
import threading
import time
from pathlib import Path

import pytest

from tests.serve.conftest import service_args

ARTIFACTS = Path(__file__).resolve().parents[2] / "build" / "test-artifacts"
pytestmark = pytest.mark.slow


def _client_loop(svc, view, prefix, n, answered, unanswered, lock):
    c = svc.client()
    for j in range(n):
        fid = f"{prefix}-{j}"
        try:
            status, _, answer = c.post_frame(view["rgb"], view["depth"], frame_id=fid, pose=view["pose"])
        except (OSError, http.client.HTTPException):  # the service died: this frame and the rest got no answer
            with lock:
                unanswered.extend(f"{prefix}-{k}" for k in range(j, n))
            return
        with lock:
            (answered.__setitem__(fid, answer) if status == 200 else unanswered.append(fid))
    c.close()


def test_sigkill_loses_no_answered_frame_and_resends_are_stored_once(station_data, tmp_path):
    from twinspect.serve.client import ServiceProcess

    out = tmp_path / "store"
    args = service_args(station_data, out, "--workers", "2", "--queue", "8")
    answered, unanswered, lock = {}, [], threading.Lock()
    svc = ServiceProcess(args, log=tmp_path / "service.log").start()
    threads = [threading.Thread(target=_client_loop, args=(svc, station_data["views"][c % 2], f"c{c}", 6, answered,
                                                           unanswered, lock)) for c in range(3)]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 120
    while len(answered) < 6 and time.monotonic() < deadline:
        time.sleep(0.01)
    import psutil

    workers = psutil.Process(svc.proc.pid).children(recursive=True)
    svc.kill()  # SIGKILL while the clients post
    for t in threads:
        t.join(60)
    # its workers notice and leave (a worker with images queued for the dead service once waited for ever)
    gone, alive = psutil.wait_procs(workers, timeout=60)
    assert workers and not alive, [p.pid for p in alive]
    assert len(answered) >= 6 and unanswered, (len(answered), unanswered)
    with ServiceProcess(args, log=tmp_path / "service.log") as again:
        c = again.client()
        try:
            for fid, answer in answered.items():
                status, stored = c.get_json(f"/results/{fid}")
                assert status == 200 and stored == answer, fid
            for fid in sorted(unanswered) + sorted(answered):  # every client resends what it has no answer to
                view = station_data["views"][int(fid[1]) % 2]
                status, headers, answer = c.post_frame(view["rgb"], view["depth"], frame_id=fid, pose=view["pose"])
                assert status == 200 and answer["id"] == fid
                if fid in answered:
                    assert headers.get("twinspect-resent") == "true" and answer == answered[fid]
        finally:
            c.close()
    db = sqlite3.connect(out / "results.sqlite")
    ids = [r[0] for r in db.execute("SELECT id FROM frames")]
    assert sorted(ids) == sorted(set(answered) | set(unanswered)) and len(ids) == len(set(ids)) == 18
    assert db.execute("SELECT count(*) FROM parts").fetchone()[0] == 13 * len(ids)
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    (ARTIFACTS / "kill_restart.json").write_text(json.dumps({"answered_before_kill": len(answered),
                                                             "unanswered_resent": len(unanswered),
                                                             "stored": len(ids), "stored_twice": 0}))


def test_a_worker_killed_mid_frame_is_replaced_and_the_frame_resent(service, station_data):
    import psutil

    v = station_data["views"][1]
    workers = [p for p in psutil.Process(service.pid).children() if "spawn_main" in " ".join(p.cmdline())]
    assert len(workers) == 1
    got = {}
    t = threading.Thread(target=lambda: got.update(r=service.client().post_frame(
        v["rgb"], v["depth"], frame_id="crash-1")))  # estimated from scratch: long enough to be caught at it
    c = service.client()
    try:
        t.start()
        deadline = time.monotonic() + 30
        while c.get_json("/health")[1]["workers"]["busy"] == 0 and time.monotonic() < deadline:
            time.sleep(0.005)
        workers[0].kill()
        t.join(60)
        status, headers, answer = got["r"]
        assert status == 503 and int(headers["retry-after"]) >= 1 and "stopped" in answer["error"], answer
        assert c.get_json("/results/crash-1")[0] == 404
        status, _, answer = c.post_frame(v["rgb"], v["depth"], frame_id="crash-1")  # waits for the new worker
        assert status == 200 and answer["id"] == "crash-1" and answer["pose_status"] == "ok"
        assert c.get_json("/health")[1]["workers"]["alive"] == 1
    finally:
        c.close()


def test_image_writer_does_not_wait_for_a_gone_service(tmp_path):
    """The worker's image thread stops when the service is gone; queuing more frames and closing then return
    (they once waited for ever on its full queue: an orphaned worker holding ~350 MB after a SIGKILL)."""
    from twinspect.serve.worker import _ImageWriter

    writer = _ImageWriter(None, lambda msg: False, tmp_path)  # every send fails: the service is gone
    done = threading.Event()

    def feed():
        for _ in range(5):  # the first is taken and written (badly: not a real frame), the send fails, it stops
            writer.put(None, type("Job", (), {"id": "x", "images": True})())
        writer.close()
        done.set()

    threading.Thread(target=feed, daemon=True).start()
    assert done.wait(20), "the image writer blocked on its queue after the service went away"
