"""Writing folders atomically (``sb3_forger.common.files.folder_written_atomically``)."""

import os
import re

import pytest

from sb3_forger.common import files
from sb3_forger.common.files import folder_written_atomically


def _listing(folder):
    return sorted(os.listdir(folder))


def _fill(folder, **contents):
    for name, text in contents.items():
        (folder / name).write_text(text)


def _contents(folder):
    return {name: (folder / name).read_text() for name in _listing(folder)}


def test_the_target_appears_only_complete(tmp_path):
    target = tmp_path / "out" / "data"  # the parent folder is made too
    with folder_written_atomically(target) as built:
        assert re.fullmatch(r"\.data\.[0-9a-f]{16}\.partial", built.name) and built.parent == target.parent
        assert _listing(built) == []
        _fill(built, a="1")
        (built / "sub").mkdir()
        (built / "sub" / "b").write_text("2")
        assert not target.exists()  # not even once a file is written
    assert _listing(tmp_path / "out") == ["data"]
    assert _listing(target) == ["a", "sub"] and (target / "sub" / "b").read_text() == "2"
    assert not built.exists()


def test_an_exception_in_the_block_leaves_nothing(tmp_path):
    target = tmp_path / "data"
    with pytest.raises(RuntimeError, match="disk on fire"), folder_written_atomically(target) as built:
        _fill(built, a="1")
        raise RuntimeError("disk on fire")
    assert _listing(tmp_path) == []


def test_an_existing_target_is_refused_before_anything_is_written(tmp_path):
    target = tmp_path / "data"
    target.mkdir()
    _fill(target, old="1")
    ran = []
    message = r"data already exists: choose another path or pass overwrite=True to replace it"
    with pytest.raises(FileExistsError, match=message), folder_written_atomically(target):
        ran.append(True)
    assert ran == [] and _listing(tmp_path) == ["data"] and _contents(target) == {"old": "1"}


def test_overwrite_replaces_the_whole_folder(tmp_path):
    target = tmp_path / "data"
    target.mkdir()
    _fill(target, old="1", kept_nowhere="2")
    with folder_written_atomically(target, overwrite=True) as built:
        _fill(built, new="3")
        assert _contents(target) == {"old": "1", "kept_nowhere": "2"}  # the old one until the new one is complete
    assert _contents(target) == {"new": "3"}
    assert _listing(tmp_path) == ["data"]  # the old folder, renamed aside for the swap, is gone


def test_an_existing_target_survives_a_failed_overwrite(tmp_path):
    target = tmp_path / "data"
    target.mkdir()
    _fill(target, old="1")
    with pytest.raises(ValueError, match="bad episode"), folder_written_atomically(target, overwrite=True) as built:
        _fill(built, new="2")
        raise ValueError("bad episode")
    assert _listing(tmp_path) == ["data"] and _contents(target) == {"old": "1"}


def test_the_old_folder_is_put_back_when_the_new_one_cannot_be_moved_in(tmp_path, monkeypatch):
    target = tmp_path / "data"
    target.mkdir()
    _fill(target, old="1")
    rename = os.rename
    moves = []

    def failing_rename(src, dst):
        moves.append((os.path.basename(src), os.path.basename(dst)))
        if str(src).endswith(".partial"):
            raise OSError("cross-device link")
        rename(src, dst)

    monkeypatch.setattr(files.os, "rename", failing_rename)
    with pytest.raises(OSError, match="cross-device link"), folder_written_atomically(target, overwrite=True) as built:
        _fill(built, new="2")
    monkeypatch.undo()
    # aside, the failed move in, back
    assert [(src, re.sub("[0-9a-f]{32}", "X", dst)) for src, dst in moves] == [
        ("data", ".data.old-X"),
        (built.name, "data"),
        (moves[0][1], "data"),
    ]
    assert _listing(tmp_path) == ["data"] and _contents(target) == {"old": "1"}


def test_a_target_that_appears_meanwhile_is_not_replaced_without_overwrite(tmp_path):
    target = tmp_path / "data"
    with pytest.raises(FileExistsError, match="pass overwrite=True"), folder_written_atomically(target) as built:
        _fill(built, mine="1")
        target.mkdir()  # an empty folder, which a plain rename would silently replace
    assert _listing(tmp_path) == ["data"] and _listing(target) == []


def test_a_replaced_link_is_removed_not_what_it_points_to(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    _fill(real, precious="1")
    target = tmp_path / "data"
    target.symlink_to(real, target_is_directory=True)
    with folder_written_atomically(target, overwrite=True) as built:
        _fill(built, new="2")
    assert not target.is_symlink() and _contents(target) == {"new": "2"}
    assert _contents(real) == {"precious": "1"} and _listing(tmp_path) == ["data", "real"]


def test_the_folder_gets_the_permissions_of_a_plain_mkdir(tmp_path):
    old_umask = os.umask(0o022)
    try:
        with folder_written_atomically(tmp_path / "data") as built:
            _fill(built, a="1")
    finally:
        os.umask(old_umask)
    assert (tmp_path / "data").stat().st_mode & 0o777 == 0o755  # 0o777 less the umask, not mkdtemp's 0o700


def test_leftovers_of_an_interrupted_write_do_not_block_the_next_one_and_are_removed(tmp_path):
    pytest.importorskip("fcntl", reason="without flock a running write's folder cannot be told from a leftover")
    # what a write killed while filling its folder, or during a swap, leaves behind
    partial = tmp_path / ".data.0123abcd.partial"
    partial.mkdir()
    _fill(partial, half="1")
    backup = tmp_path / ".data.old-0123abcdef"
    backup.mkdir()
    _fill(backup, older="0")
    # names of other targets' leftovers, or not leftovers at all
    unrelated = [".data.notes", ".database.0123abcd.partial", ".data.x.y.partial", "data.0123abcd.partial"]
    for name in unrelated:
        (tmp_path / name).mkdir()
    with folder_written_atomically(tmp_path / "data") as built:
        assert not partial.exists() and not backup.exists()  # removed before the new folder is filled
        _fill(built, whole="2")
    assert _contents(tmp_path / "data") == {"whole": "2"}
    assert _listing(tmp_path) == sorted(["data", *unrelated])


def test_a_running_writes_folder_is_not_taken_for_a_leftover(tmp_path):
    pytest.importorskip("fcntl", reason="without flock a running write's folder cannot be told from a leftover")
    target = tmp_path / "data"
    # leaving its block, the first write, which may not overwrite, finds the target the second one wrote
    with pytest.raises(FileExistsError, match="pass overwrite=True"), folder_written_atomically(target) as first:
        _fill(first, first="1")
        with folder_written_atomically(target) as second:
            _fill(second, second="2")
        # the second write cleaned up before it started and after its swap, and left the running one's folder alone
        assert _contents(first) == {"first": "1"}
    assert _listing(tmp_path) == ["data"] and _contents(target) == {"second": "2"}
