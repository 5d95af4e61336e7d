"""The result store: one row per frame and per part, a frame id stored once, kept across a reopen."""

import sqlite3

import pytest

from twinspect.core.errors import DataFormatError
from twinspect.serve.store import Store


def _record(frame_id, banner="PASS", scene=None):
    verdicts = [{"part_index": i, "part_name": f"p{i}", "part_type": "coil", "verdict": "ok", "score": 0.9,
                 "evidence": {"reason": "ok"}} for i in range(3)]
    return {"id": frame_id, "scene": scene, "banner": banner, "pose_status": "ok", "verdicts": verdicts}


def _parts(record):
    return [{**v, "words": f"{v['part_name']} is as the twin"} for v in record["verdicts"]]


def test_put_get_since_and_reopen(tmp_path):
    st = Store(tmp_path, "motor")
    for k in range(3):
        r = _record(f"f{k}")
        seq, new = st.put(r, _parts(r), 1000.0 + k)
        assert new and seq == k + 1
    again = _record("f1", banner="FAIL")
    assert st.put(again, _parts(again), 2000.0) == (2, False)  # the same frame id is never stored twice
    assert st.get("f1")["banner"] == "PASS" and st.get("f1")["seq"] == 2
    assert [r["id"] for r in st.since(1)] == ["f1", "f2"]
    assert [r["id"] for r in st.since(after_time=1000.5)] == ["f1", "f2"]
    assert [r["id"] for r in st.latest(2)] == ["f2", "f1"]
    st.set_scene_pose("s", {"R": [1, 0, 0, 0, 1, 0, 0, 0, 1], "t_mm": [0, 0, 0]})
    st.close()
    st = Store(tmp_path, "motor")
    assert st.count() == 3 and st.get("f0")["id"] == "f0"
    assert st.scene_state("s")[0]["t_mm"] == [0, 0, 0]
    st.close()
    db = sqlite3.connect(tmp_path / "results.sqlite")
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert db.execute("SELECT count(*) FROM parts").fetchone()[0] == 9
    assert db.execute("SELECT words FROM parts WHERE part_name = 'p0' LIMIT 1").fetchone()[0] == "p0 is as the twin"


def test_store_of_another_model_is_refused(tmp_path):
    Store(tmp_path, "motor").close()
    with pytest.raises(DataFormatError, match="holds results of model 'motor'"):
        Store(tmp_path, "pump")


@pytest.mark.parametrize("fsync, level", [(False, 1), (True, 2)])
def test_fsync_chooses_the_commit_durability(tmp_path, fsync, level):
    """Without fsync a commit is the operating system's (a crash of the service keeps it: tests/serve/test_kill.py);
    with it, each commit waits for the disk (SQLite synchronous NORMAL = 1, FULL = 2)."""
    st = Store(tmp_path, "motor", fsync=fsync)
    try:
        assert st._db.execute("PRAGMA synchronous").fetchone()[0] == level
        r = _record("f0")
        assert st.put(r, _parts(r), 1.0) == (1, True)
    finally:
        st.close()
