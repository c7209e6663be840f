"""Names that are data, never paths, and writes that never lose data.

Three rules every writer and reader of the package follows:

* **Names** (agent, experiment and run names) match one grammar, :data:`NAME_RE`: letters,
  digits, ``_``, ``-`` and ``.``, not starting with a dot, at most :data:`NAME_MAX` characters.
  :func:`check_name` enforces it with a message that names the offending value and where it
  came from. A checked name can be used as one path component: it holds no separator, no
  ``..``, no NUL and nothing a file system would read differently.
* **Paths** under an output folder are built with :func:`inside`, which resolves the result
  (symbolic links included) and refuses anything outside the folder.
* **Writes** go through :func:`atomic_write` (or :func:`atomic_write_text` /
  :func:`atomic_write_bytes`): the data goes to a temporary file in the same folder, is flushed
  and fsynced, and replaces the target with :func:`os.replace`. A kill or a full disk leaves
  either the previous file or the new one, never a truncated one, and the error names the file.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from posc_env.errors import InputTypeError, ValidationError

#: Longest accepted name.
NAME_MAX = 64
#: The name grammar: letters, digits, ``_ - .``; first character not a dot.
NAME_RE = re.compile(rf"[A-Za-z0-9_\-][A-Za-z0-9_.\-]{{0,{NAME_MAX - 1}}}")


def check_name(name: Any, what: str = "name") -> str:
    """Return ``name`` if it matches :data:`NAME_RE`, else raise :class:`ValidationError`.

    Parameters
    ----------
    name : str
        The candidate.
    what : str
        What the name is, for the message (``"agent name"``, ``"--exp-name"``).

    Raises
    ------
    InputTypeError
        ``name`` is not a string.
    ValidationError
        ``name`` is empty, too long, starts with a dot, or holds a character outside
        ``[A-Za-z0-9_.-]``.
    """
    if not isinstance(name, str):
        raise InputTypeError(f"{what} must be a string; found {type(name).__name__}")
    if NAME_RE.fullmatch(name):
        return name
    shown = name.encode("unicode_escape", "backslashreplace").decode("ascii")
    if not name:
        why = "it is empty"
    elif len(name) > NAME_MAX:
        why = f"it has {len(name)} characters (at most {NAME_MAX})"
    elif name.startswith("."):
        why = "it starts with a dot"
    else:
        bad = next(c for c in name if not re.fullmatch(r"[A-Za-z0-9_.\-]", c))
        why = f"it contains '{bad.encode('unicode_escape', 'backslashreplace').decode('ascii')}'"
    raise ValidationError(
        f"{what} '{shown}' is not a valid name: {why}; names use letters, digits, '_', '-' and "
        f"'.', do not start with a dot and have at most {NAME_MAX} characters"
    )


def inside(folder: str | os.PathLike[str], *parts: str) -> Path:
    """``folder / parts...``, resolved, refused unless it lies inside ``folder`` (resolved).

    Raises
    ------
    ValidationError
        The joined path leaves ``folder`` (``..``, an absolute part, or a symbolic link that
        points elsewhere).
    """
    base = Path(folder).resolve()
    target = base.joinpath(*parts).resolve()
    if target != base and base not in target.parents:
        raise ValidationError(
            f"{Path(folder).joinpath(*parts)} leaves its folder {Path(folder)} (it resolves to "
            f"{target})"
        )
    return target


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str], mode: str = "w", **kwargs: Any) -> Iterator[IO]:
    """Open a temporary file beside ``path``; on success fsync it and replace ``path`` with it.

    ``mode`` is ``"w"`` (text; ``kwargs`` go to :func:`open`, e.g. ``encoding``, ``newline``)
    or ``"wb"``. On any error the temporary file is removed, ``path`` is left as it was, and an
    :class:`OSError` is re-raised with ``path`` named in its message.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write mode must be 'w' or 'wb'; found {mode!r}")
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if mode == "w":
        kwargs.setdefault("encoding", "utf-8")
    fd, tmp = _temp_in(folder, target.name)
    try:
        os.chmod(tmp, _mode_for(target))  # mkstemp makes 0600; keep what open() would give
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and str(target) not in str(exc):
            raise OSError(exc.errno, f"cannot write {target}: {exc.strerror or exc}") from exc
        raise
    _fsync_dir(folder)


def atomic_write_text(path: str | os.PathLike[str], text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (:func:`atomic_write`); return the path."""
    with atomic_write(path, "w", encoding=encoding) as f:
        f.write(text)
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`atomic_write`); return the path."""
    with atomic_write(path, "wb") as f:
        f.write(data)
    return Path(path)


def _temp_in(folder: Path, name: str) -> tuple[int, str]:
    try:
        return tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write {folder / name}: {exc.strerror or exc}") from exc


def _mode_for(target: Path) -> int:
    """The existing file's permission bits, else ``0o666`` less the process's umask."""
    try:
        return stat.S_IMODE(target.stat().st_mode)
    except OSError:
        return 0o666 & ~_umask()


def _umask() -> int:
    """The process's umask, read without changing it (Linux), else the usual 0o022."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    return 0o022


def _fsync_dir(folder: Path) -> None:
    """Make the rename durable (best effort: not every platform can open a folder)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
