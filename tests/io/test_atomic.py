"""Atomic writes and output folders: a file in the way, a path under a file or a read-only folder is one
OutputError naming the path; temp files of a killed run are removed at the start of the next."""

import os
import shutil
import subprocess
from contextlib import contextmanager

import pytest

from twinspect.core import TwinspectError
from twinspect.io.atomic import (
    OutputError,
    atomic_write_bytes,
    prepare_output_dir,
    remove_stale_temp_files,
    write_json,
)


@contextmanager
def unwritable(folder):
    """Make ``folder`` unwritable: ``chattr +i`` as root (where the file system supports it), else chmod 0555."""
    folder.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0:
        folder.chmod(0o555)
        try:
            yield
        finally:
            folder.chmod(0o755)
        return
    chattr = shutil.which("chattr")
    if chattr is None or subprocess.run([chattr, "+i", str(folder)], capture_output=True).returncode != 0:
        pytest.skip("running as root without a working chattr +i: no way to make a folder unwritable")
    try:
        yield
    finally:
        subprocess.run([chattr, "-i", str(folder)], check=True)


def test_output_error_is_a_twinspect_error_and_an_os_error():
    assert issubclass(OutputError, TwinspectError) and issubclass(OutputError, OSError)


def test_out_is_a_file_or_under_a_file(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(OutputError, match=r"--out .*afile: is a file; expected a folder"):
        prepare_output_dir(f)
    with pytest.raises(OutputError, match=r"afile/sub: cannot write here: .*afile is a file"):
        prepare_output_dir(f / "sub")
    with pytest.raises(OutputError, match=r"afile/sub/r\.json: cannot write here"):
        write_json(f / "sub" / "r.json", {})
    with pytest.raises(OutputError, match="cannot write"):
        atomic_write_bytes(tmp_path, b"")  # the target is a folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_unwritable_folder(tmp_path):
    ro = tmp_path / "ro"
    with unwritable(ro):
        with pytest.raises(OutputError, match=r"--out .*ro: folder is not writable"):
            prepare_output_dir(ro)
        with pytest.raises(OutputError, match=r"ro/sub: cannot create the folder"):
            prepare_output_dir(ro / "sub")
        with pytest.raises(OutputError, match=r"ro/x\.json: cannot write"):
            write_json(ro / "x.json", {"a": 1})
    assert list(ro.iterdir()) == []


def test_stale_temp_files_are_removed(tmp_path):
    (tmp_path / "scenes" / "000001").mkdir(parents=True)
    stale = [tmp_path / ".manifest.json.k3j2.tmp", tmp_path / "scenes" / "000001" / ".defects.json.x.tmp"]
    for p in stale:
        p.write_bytes(b"half")
    keep = tmp_path / "scenes" / "000001" / "defects.json"
    keep.write_text("{}")
    assert sorted(remove_stale_temp_files(tmp_path)) == sorted(stale)
    assert keep.is_file() and not any(p.exists() for p in stale)
    assert remove_stale_temp_files(tmp_path / "missing") == []
