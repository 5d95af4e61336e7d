"""The station service over HTTP: answers, the store, resends, scenes, bad uploads (4xx), a full queue (503)."""

import json
import sqlite3
import threading

import numpy as np
import pytest

from twinspect.io.images import encode_png

pytestmark = pytest.mark.slow


def _post(svc, view, **fields):
    c = svc.client()
    try:
        return c.post_frame(view["rgb"], view["depth"], **fields)
    finally:
        c.close()


def test_answer_store_images_and_resend(service, station_data):
    v = station_data["views"][0]
    status, headers, answer = _post(service, v, frame_id="frame-a", pose=v["pose"])
    assert status == 200, answer
    assert answer["id"] == "frame-a" and answer["pose_status"] == "ok" and answer["pose_source"] == "external"
    assert answer["banner"] == "FAIL" and len(answer["verdicts"]) == 13
    assert [x["part_name"] for x in answer["verdicts"] if x["verdict"] == "position"] == ["coil_04"]
    assert set(answer["service_ms"]) == {"upload", "wait_for_worker", "decode", "decode_color_overlapped", "worker"}
    assert "twinspect-resent" not in headers
    c = service.client()
    try:
        status, stored = c.get_json("/results/frame-a")
        assert status == 200 and stored == answer
        for link in (answer["links"]["overlay"], answer["links"]["depth_dev"], answer["links"]["crops"]["coil_04"]):
            status, h, data = c.request("GET", link)  # waits while the worker writes them
            assert status == 200 and h["content-type"] == "image/png" and data[:4] == b"\x89PNG", link
        status, h, data = c.request("GET", answer["links"]["rgb"])
        assert data == v["rgb"]  # the upload, as sent
        status, listing = c.get_json("/results?since=0")
        assert status == 200 and "frame-a" in [r["id"] for r in listing["results"]]
        status, health = c.get_json("/health")
        assert health["model"] == "axial_flux_motor" and health["workers"]["alive"] == 1
        assert health["renderer"] == "moderngl" and health["queue"]["length"] == 0 and health["uptime_s"] > 0
    finally:
        c.close()
    status, headers, again = _post(service, station_data["views"][1], frame_id="frame-a")
    assert status == 200 and headers.get("twinspect-resent") == "true" and again == answer
    db = sqlite3.connect(service.out / "results.sqlite")
    assert db.execute("SELECT count(*) FROM frames WHERE id = 'frame-a'").fetchone()[0] == 1
    assert db.execute("SELECT count(*) FROM parts JOIN frames ON frame_seq = seq WHERE id = 'frame-a'"
                      ).fetchone()[0] == 13
    words = db.execute("SELECT words FROM parts JOIN frames ON frame_seq = seq WHERE id = 'frame-a' AND "
                       "verdict = 'position'").fetchone()[0]
    assert words.startswith("coil_04 ")


def test_views_of_a_scene_carry_the_pose(service, station_data):
    v0, v1 = station_data["views"]
    s0, _, a0 = _post(service, v0, frame_id="scene-v0", scene="cell-1", world_to_camera=v0["w2c"])
    s1, _, a1 = _post(service, v1, frame_id="scene-v1", scene="cell-1", world_to_camera=v1["w2c"])
    assert (s0, s1) == (200, 200)
    assert a0["pose_source"] == "global" and a0["view"] == 0
    assert a1["pose_source"] == "carried" and a1["view"] == 1 and a1["pose_status"] == "ok"
    assert a1["banner"] == "FAIL" and a1["world_to_camera"] is not None


def test_unjudgeable_frame_is_answered_unknown(service, station_data):
    v = station_data["views"][0]
    no_depth = {**v, "depth": encode_png(np.zeros((480, 640), np.uint16))}
    status, _, answer = _post(service, no_depth, frame_id="no-depth")
    assert status == 200 and answer["banner"] == "CANNOT TELL"
    assert {x["verdict"] for x in answer["verdicts"]} == {"unknown"}
    assert answer["reason"] == "the frame has no valid depth"


def _bad_cases(v):
    small_rgb = encode_png(np.zeros((100, 120, 3), np.uint8))
    small_depth = encode_png(np.zeros((100, 120), np.uint16))
    eight_bit = encode_png(np.zeros((480, 640), np.uint8))
    rgb, depth = ("rgb.png", v["rgb"]), ("depth.png", v["depth"])
    return {
        "missing rgb": ({}, {"depth": depth}, 400, "missing the file field 'rgb'"),
        "missing depth": ({}, {"rgb": rgb}, 400, "missing the file field 'depth'"),
        "empty rgb": ({}, {"rgb": ("rgb.png", b""), "depth": depth}, 400, "rgb: the uploaded file is empty"),
        "rgb not an image": ({}, {"rgb": ("rgb.png", b"hello, world"), "depth": depth}, 415, "rgb: not an image"),
        "depth not an image": ({}, {"rgb": rgb, "depth": ("d.png", b"{}" * 40)}, 415, "depth: not an image"),
        "truncated rgb": ({}, {"rgb": ("rgb.png", v["rgb"][:2000]), "depth": depth}, 400,
                          "rgb: truncated PNG"),
        "rgb wrong size": ({}, {"rgb": ("rgb.png", small_rgb), "depth": depth}, 422,
                           "rgb: colour image is 120x100 px but the camera is 640x480"),
        "depth wrong size": ({}, {"rgb": rgb, "depth": ("d.png", small_depth)}, 422,
                             "depth: depth image is 120x100 px but the camera is 640x480"),
        "depth 8-bit": ({}, {"rgb": rgb, "depth": ("d.png", eight_bit)}, 422,
                        "depth: expected a one-channel 16-bit PNG, got 8-bit gray"),
        "pose not JSON": ({"pose": "{R: 1"}, {"rgb": rgb, "depth": depth}, 422, "pose: not valid JSON"),
        "pose not a rotation": ({"pose": json.dumps({"R": [1, 2, 3, 4, 5, 6, 7, 8, 9], "t_mm": [0, 0, 500]})},
                                {"rgb": rgb, "depth": depth}, 422, "pose:"),
        "pose without t_mm": ({"pose": json.dumps({"R": [1, 0, 0, 0, 1, 0, 0, 0, 1]})}, {"rgb": rgb, "depth": depth},
                              422, "missing the field 't_mm'"),
        "world_to_camera bad": ({"world_to_camera": "[1, 2]", "scene": "s1"}, {"rgb": rgb, "depth": depth}, 422,
                                "world_to_camera[0]: expected an object"),
        "depth scale not a number": ({"depth_scale": "a lot"}, {"rgb": rgb, "depth": depth}, 422,
                                     "depth_scale must be a number"),
        "depth scale negative": ({"depth_scale": "-1"}, {"rgb": rgb, "depth": depth}, 422,
                                 "depth_scale must be a positive number"),
        "frame id with a path": ({"frame_id": "../etc"}, {"rgb": rgb, "depth": depth}, 400, "frame_id must be"),
        "rgb as text": ({"rgb": "not a file"}, {"depth": depth}, 400, "'rgb' must be a file upload"),
    }


@pytest.mark.parametrize("case", list(_bad_cases({"rgb": b"", "depth": b""})))
def test_bad_upload_is_a_one_line_4xx(service, station_data, case):
    from twinspect.serve.client import multipart

    fields, files, code, expect = _bad_cases(station_data["views"][0])[case]
    body, ctype = multipart(fields, files)
    c = service.client()
    try:
        status, headers, data = c.request("POST", "/inspect", body, ctype)
    finally:
        c.close()
    err = json.loads(data)
    assert status == code and err["status"] == code, (case, err)
    assert expect in err["error"] and "\n" not in err["error"], (case, err)


def test_not_multipart_unknown_path_and_bad_query_are_4xx(service):
    c = service.client()
    try:
        status, _, data = c.request("POST", "/inspect", b'{"rgb": 1}', "application/json")
        assert status == 415 and "multipart/form-data" in json.loads(data)["error"]
        assert c.get_json("/nope")[0] == 404
        assert c.get_json("/results/never-posted") == (404, {"error": "no result for frame 'never-posted'",
                                                             "status": 404})
        status, err = c.get_json("/results?since=yesterday")
        assert status == 422 and "since must be a sequence number or an ISO 8601 time" in err["error"]
        assert c.get_json("/results?limit=0")[0] == 422
        assert c.get_json("/results?since=2000-01-01T00:00:00Z")[0] == 200
    finally:
        c.close()


def test_frames_beyond_the_queue_get_503_with_retry_after(service, station_data):
    """The module's service has one worker and no queue: of three frames at once, at least one is refused."""
    v = station_data["views"][0]
    answers = {}

    def post(k):
        answers[f"burst-{k}"] = _post(service, v, frame_id=f"burst-{k}", pose=v["pose"])

    threads = [threading.Thread(target=post, args=(k,)) for k in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    codes = sorted(a[0] for a in answers.values())
    assert codes[0] == 200 and codes[-1] == 503, codes
    refused = [k for k, a in answers.items() if a[0] == 503]
    c = service.client()
    try:
        for k in refused:  # refused, not stored: it can be sent again
            assert int(answers[k][1]["retry-after"]) >= 1 and "the queue is full" in answers[k][2]["error"]
            assert c.get_json(f"/results/{k}")[0] == 404
        assert _post(service, v, frame_id=refused[0], pose=v["pose"])[0] == 200
    finally:
        c.close()
