"""The service's form parser, without a service: parts by name, files against text fields, malformed forms."""

from __future__ import annotations

import pytest

from twinspect.serve.client import multipart
from twinspect.serve.errors import BadRequest
from twinspect.serve.upload import MAX_PARTS, parse_form


def test_files_and_fields_come_back_as_sent():
    data = bytes(range(256)) * 300  # every byte value, CR LF and dashes included, across chunk-sized runs
    body, ctype = multipart({"frame_id": "f-1", "pose": '{"R": [1, 0, 0]}'},
                            {"rgb": ("rgb.png", data), "depth": ("depth.png", b"--" + data[::-1])})
    form = parse_form(body, ctype)
    assert set(form) == {"frame_id", "pose", "rgb", "depth"}
    assert form["rgb"].data == data and form["rgb"].filename == "rgb.png"
    assert form["depth"].data == b"--" + data[::-1]
    assert form["frame_id"].data == b"f-1" and form["frame_id"].filename is None
    assert form["pose"].data == b'{"R": [1, 0, 0]}'


def test_a_repeated_field_keeps_its_last_part():
    body, ctype = multipart({}, {"rgb": ("a.png", b"first")})
    boundary = ctype.split("boundary=")[1]
    second = f'--{boundary}\r\nContent-Disposition: form-data; name="rgb"; filename="b.png"\r\n\r\nsecond\r\n'
    body = body.replace(f"--{boundary}--".encode(), second.encode() + f"--{boundary}--".encode())
    assert parse_form(body, ctype)["rgb"].data == b"second"


@pytest.mark.parametrize("case", ["truncated", "no boundary in the type", "not multipart data", "nameless part",
                                  "too many parts"])
def test_malformed_forms_are_bad_requests(case):
    body, ctype = multipart({"a": "1"}, {"rgb": ("rgb.png", b"x" * 1000)})
    if case == "truncated":
        body = body[: len(body) // 2]
    elif case == "no boundary in the type":
        ctype = "multipart/form-data"
    elif case == "not multipart data":
        body = b"rgb=1&depth=2"
    elif case == "nameless part":
        body = body.replace(b'name="a"', b'label="a"')
    else:
        body, ctype = multipart({f"f{i}": "v" for i in range(MAX_PARTS + 1)}, {})
    with pytest.raises(BadRequest, match="malformed multipart form") as err:
        parse_form(body, ctype)
    assert err.value.status == 400 and "\n" not in str(err.value)
