"""A write the system refuses (read-only file system, full disk, no permission) is a one-line error
naming the path, the old file survives, and `check_writable_dir` finds it out before any work, creating
nothing. The faults are made by failing the system call: chmod does not stop a test running as root."""

import errno
import os

import pytest

from mbabench.errors import MbabenchError
from mbabench.io import check_writable_dir, check_writable_file, write_json, write_text


def _refuse(monkeypatch, name, err):
    def refused(*args, **kwargs):
        raise OSError(err, os.strerror(err))
    monkeypatch.setattr(os, name, refused)


@pytest.mark.parametrize("err, words", [(errno.ENOSPC, "no space left on the device"), (errno.EROFS, "read-only file system"),
                                        (errno.EACCES, "permission denied"), (errno.EDQUOT, "disk quota exceeded")])
def test_a_refused_write_names_the_path_and_keeps_the_old_file(tmp_path, monkeypatch, err, words):
    path = tmp_path / "result.json"
    write_json(path, {"old": 1})
    _refuse(monkeypatch, "replace", err)
    with pytest.raises(MbabenchError) as e:
        write_text(path, "new")
    assert str(e.value) == f"cannot write {path}: {words}"
    monkeypatch.undo()
    assert path.read_text() == '{\n  "old": 1\n}\n' and os.listdir(tmp_path) == ["result.json"]  # no temp file left


def test_other_os_errors_are_not_disguised(tmp_path, monkeypatch):
    _refuse(monkeypatch, "replace", errno.EIO)
    with pytest.raises(OSError) as e:
        write_text(tmp_path / "x.txt", "x")
    assert not isinstance(e.value, MbabenchError) and e.value.errno == errno.EIO


def test_check_writable_dir_creates_nothing_and_refuses_early(tmp_path, monkeypatch):
    target = tmp_path / "a" / "b" / "c"
    assert check_writable_dir(target) == target and os.listdir(tmp_path) == []
    (tmp_path / "file").write_text("x")
    with pytest.raises(MbabenchError, match="file is a file, not a folder"):
        check_writable_dir(tmp_path / "file" / "out")
    with pytest.raises(MbabenchError, match="is a folder: give a file path"):
        check_writable_file(tmp_path)
    _refuse(monkeypatch, "open", errno.EROFS)
    with pytest.raises(MbabenchError, match=f"cannot write {target}: read-only file system"):
        check_writable_dir(target)
