"""seethrough_pgm.atomic: modes as a plain open() gives them, atomic replace, cleanup on error."""

from __future__ import annotations

import os
import stat

import pytest

from seethrough_pgm.atomic import atomic_path, write_json, write_text


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


@pytest.fixture
def umask():
    """Set a umask for the test and restore the old one after."""
    old = os.umask(0o022)
    yield lambda m: os.umask(m)
    os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077])
def test_new_file_gets_the_mode_of_a_plain_open(tmp_path, umask, mask):
    umask(mask)
    plain = tmp_path / "plain.json"
    with open(plain, "w") as fh:
        fh.write("{}\n")
    write_json(tmp_path / "a.json", {"a": 1})
    with atomic_path(tmp_path / "b.png") as tmp:
        tmp.write_bytes(b"x")
    assert _mode(tmp_path / "a.json") == _mode(plain) == 0o666 & ~mask
    assert _mode(tmp_path / "b.png") == 0o666 & ~mask


def test_replacing_keeps_the_existing_mode(tmp_path, umask):
    umask(0o022)
    p = tmp_path / "a.txt"
    p.write_text("old")
    os.chmod(p, 0o640)
    write_text(p, "new")
    assert p.read_text() == "new" and _mode(p) == 0o640
    os.chmod(p, 0o604)
    with atomic_path(p) as tmp:  # a writer that replaces the temporary file itself
        tmp.unlink()
        tmp.write_text("newer")
    assert p.read_text() == "newer" and _mode(p) == 0o604


def test_replace_is_atomic_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "sub" / "a.json"  # the folder is made
    write_json(p, {"v": 1}, indent=None)
    ino = os.stat(p).st_ino
    with atomic_path(p) as tmp:
        tmp.write_text('{"v": 2}\n')
        assert p.read_text() == '{"v": 1}\n'  # readers see the old file until the block ends
        assert tmp.parent == p.parent and tmp.suffix == ".json" and tmp.name.startswith(".a.json.tmp-")
    assert p.read_text() == '{"v": 2}\n'
    assert os.stat(p).st_ino != ino  # renamed over, not rewritten in place
    assert sorted(f.name for f in p.parent.iterdir()) == ["a.json"]


def test_failure_leaves_the_old_file_and_removes_the_temporary(tmp_path):
    p = tmp_path / "a.json"
    p.write_text("old\n")
    os.chmod(p, 0o644)
    with pytest.raises(RuntimeError, match="writer failed"):
        with atomic_path(p) as tmp:
            tmp.write_text("half")
            raise RuntimeError("writer failed")
    assert p.read_text() == "old\n" and _mode(p) == 0o644
    assert [f.name for f in tmp_path.iterdir()] == ["a.json"]
    # non-finite floats are refused before anything is written
    with pytest.raises(ValueError):
        write_json(p, {"x": float("nan")})
    assert p.read_text() == "old\n"
    assert [f.name for f in tmp_path.iterdir()] == ["a.json"]
    # no old file: a failure leaves nothing
    q = tmp_path / "new.json"
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(q) as tmp:
            tmp.write_text("half")
            raise KeyboardInterrupt
    assert not q.exists() and [f.name for f in tmp_path.iterdir()] == ["a.json"]


def test_umask_is_read_without_changing_it(umask):
    from seethrough_pgm.atomic import _umask

    umask(0o027)
    assert _umask() == 0o027
    assert os.umask(0o027) == 0o027  # still set
