"""Files are written whole: an error while writing keeps the old file and leaves no temporary."""
import os

import pytest

from shunjun_drake.atomic import atomic_path, write_bytes, write_text


def test_write_replaces_the_file_whole(tmp_path):
    dut = tmp_path / "out.json"
    dut.write_text("old")
    assert write_text(dut, "new") == dut
    assert dut.read_text() == "new"
    write_bytes(dut, b"\x00\x01")
    assert dut.read_bytes() == b"\x00\x01"
    assert sorted(os.listdir(tmp_path)) == ["out.json"]


def test_an_error_keeps_the_old_file_and_no_temporary(tmp_path):
    dut = tmp_path / "plot.png"
    dut.write_bytes(b"old")
    with pytest.raises(RuntimeError, match="disk full"):
        with atomic_path(dut) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".png"  # the format stays readable
            tmp.write_bytes(b"half a pl")
            raise RuntimeError("disk full")
    assert dut.read_bytes() == b"old"
    assert sorted(os.listdir(tmp_path)) == ["plot.png"]


def test_a_new_file_keeps_the_usual_permissions(tmp_path):
    dut = write_text(tmp_path / "a.txt", "x")
    umask = os.umask(0)
    os.umask(umask)
    assert dut.stat().st_mode & 0o777 == 0o666 & ~umask
