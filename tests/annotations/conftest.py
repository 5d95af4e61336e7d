"""Fixtures of the annotation tests: a tiny synthetic dataset in ``tmp_path``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.annotations.synthetic import Dataset, make_dataset


@pytest.fixture
def dataset(tmp_path: Path) -> Dataset:
    return make_dataset(tmp_path / "ds")


@pytest.fixture
def edit_json():
    """``edit_json(path, fn)``: load the JSON at ``path``, let ``fn`` change it in place, write it back."""

    def edit(path: Path, fn) -> None:
        data = json.loads(path.read_text())
        fn(data)
        path.write_text(json.dumps(data))

    return edit
