"""posc_env.files: the name grammar, paths kept inside their folder, atomic writes."""

from __future__ import annotations

import errno
import os
import stat

import pytest

from posc_env.errors import InputTypeError, ValidationError
from posc_env.files import atomic_write, atomic_write_text, check_name, inside


@pytest.mark.parametrize("name", ["agent_1", "a", "A-b.c_9", "x" * 64, "_lead", "-dash"])
def test_names_inside_the_grammar(name):
    assert check_name(name) == name


@pytest.mark.parametrize(
    ("name", "why"),
    [
        ("", "it is empty"),
        ("x" * 65, "it has 65 characters"),
        (".hidden", "it starts with a dot"),
        ("../x", "it starts with a dot"),
        ("a/b", "it contains '/'"),
        ("a\x00", r"it contains '\\x00'"),
        ("\udc80", r"it contains '\\udc80'"),
        ("é", r"it contains '\\xe9'"),
    ],
)
def test_names_outside_the_grammar(name, why):
    with pytest.raises(ValidationError, match=f"agent name .* is not a valid name: {why}"):
        check_name(name, "agent name")


def test_name_must_be_a_string():
    with pytest.raises(InputTypeError, match="--exp-name must be a string; found int"):
        check_name(5, "--exp-name")


def test_inside(tmp_path):
    assert inside(tmp_path, "a", "b.json") == (tmp_path / "a" / "b.json").resolve()
    with pytest.raises(ValidationError, match="leaves its folder"):
        inside(tmp_path, "..", "x")
    with pytest.raises(ValidationError, match="leaves its folder"):
        inside(tmp_path, "/etc/passwd")
    (tmp_path / "link").symlink_to("/tmp")
    with pytest.raises(ValidationError, match="leaves its folder"):
        inside(tmp_path, "link", "x")


def test_atomic_write_keeps_the_old_file_on_a_full_disk(tmp_path, monkeypatch):
    target = tmp_path / "out.json"
    target.write_text("old")
    os.chmod(target, 0o640)

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError, match=r"cannot write .*out\.json: No space left on device"):
        atomic_write_text(target, "new")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]  # no temporary file left
    monkeypatch.undo()
    atomic_write_text(target, "new")
    assert target.read_text() == "new" and stat.S_IMODE(target.stat().st_mode) == 0o640


def test_atomic_write_new_file_mode_and_errors(tmp_path):
    fresh = atomic_write_text(tmp_path / "new.txt", "x")
    assert stat.S_IMODE(fresh.stat().st_mode) & 0o044  # readable by others, not mkstemp's 0600
    with pytest.raises(OSError, match=r"cannot write .*missing.*x\.txt"):
        atomic_write_text(tmp_path / "missing" / "x.txt", "x")
    with pytest.raises(ValueError, match="mode must be 'w' or 'wb'"):
        with atomic_write(tmp_path / "y", "a"):
            pass
    with pytest.raises(RuntimeError), atomic_write(tmp_path / "z.txt") as f:
        f.write("partial")
        raise RuntimeError
    assert not (tmp_path / "z.txt").exists()
