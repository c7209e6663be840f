"""Scenario files: :func:`load` and :func:`save` in YAML or JSON, by extension.

The file holds the plain-data format of :func:`posc_env.scenarios.from_dict` (agents, pattern,
graphs, switching, disturbance, generator gain, ``w0``, ``x0_range``, ``gamma``)::

    name: two-agents
    agents:
      - {name: a, A: [[-1.0]], B: [[1.0]], C: [[1.0]], D: [[1.0]]}
      - {name: b, A: [[-2.0]], B: [[1.0]], C: [[1.0]], D: [[0.5]]}
    pattern: {A0: [[0.0]], C0: [[1.0]]}
    graphs: [[[a, b]]]
    switching: {kind: periodic, period: 10.0}
    generator_gain: 2.0
    w0: {a: [1.0], b: [2.0]}

Reading is bounded, whatever the path points at:

- Only **regular files** are read (a symbolic link to one is followed). The file is opened
  without blocking (``O_NONBLOCK``) and checked with ``fstat`` before anything is read, so a
  FIFO, ``/dev/zero``, ``/dev/urandom``, a terminal, a folder or a loop of symbolic links is
  refused at once, naming the file.
- At most :data:`MAX_FILE_BYTES` bytes are read, counted while reading (the size the file
  system reports is not trusted: ``/proc`` files report 0).
- ``.yaml`` / ``.yml`` files are read with PyYAML's safe loader *without aliases or merge
  keys*: an anchor (``&a``) and its aliases (``*a``) would let a file of a few hundred bytes
  expand into billions of nodes (the "billion laughs"), so any alias is refused with the line
  it is on; a scenario file never needs one. ``.json`` files are read with :mod:`json`.
- **Duplicate keys** are refused in both formats, at any depth, naming the key and its field
  path (``agents[1]: duplicate key 'A'``): JSON and YAML parsers otherwise keep the last one
  silently.
- Documents nested deeper than Python's recursion limit are refused.

Every error names the file and the field: ``my.yaml: agents[2] (agent_3): B must be
nonnegative; B[1, 0] = -0.5 is negative``. :func:`save` writes atomically
(:func:`posc_env.files.atomic_write_text`): a full disk or a kill leaves the previous file
intact, and the error names the file. What the format does not carry is not saved: a
scenario's ``published`` design data, and callable disturbances (an error).
"""

from __future__ import annotations

import errno
import json
import os
import stat
from pathlib import Path
from typing import Any

from posc_env.errors import ValidationError
from posc_env.files import atomic_write_text
from posc_env.model.scenario import Scenario
from posc_env.scenarios import from_dict, to_dict
from posc_env.validation import short_repr

__all__ = ["load", "save"]

FORMATS = {".yaml": "yaml", ".yml": "yaml", ".json": "json"}

#: Largest scenario file read (bytes), counted while reading. A scenario of 10,000 agents with
#: 3x3 matrices is about 2 MB in JSON, 20,000 agents with 1x1 matrices and a chain of edges by
#: name 1.9 MB; 8 MiB leaves room for four times that and bounds the parse: PyYAML's pure
#: Python safe loader (the one that can refuse aliases) reads about 0.1 MB/s, so the largest
#: YAML file accepted parses in about a minute, the largest JSON file in a few seconds.
MAX_FILE_BYTES = 8 * 2**20

#: Bytes asked of the file system per read.
_CHUNK = 2**20


class _DuplicateKey(Exception):
    """A mapping holds a key twice: ``path`` (a field path) and ``key``; ``lines`` for YAML."""

    def __init__(self, path: str, key: Any, lines: tuple[int, int] | None = None) -> None:
        super().__init__(path, key)
        self.path, self.key, self.lines = path, key, lines

    def message(self, file: Path) -> str:
        where = f"{self.path}: " if self.path else ""
        lines = f" (lines {self.lines[0]} and {self.lines[1]})" if self.lines else ""
        key = short_repr(self.key)
        return (
            f"{file}: {where}duplicate key {key}{lines}; a key may appear only once (the parser "
            "would silently keep the last one)"
        )


def _field_path(parts: list[Any]) -> str:
    """``["agents", 1, "A"]`` -> ``"agents[1].A"``."""
    out = ""
    for part in parts:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _yaml_loader() -> Any:
    """PyYAML's SafeLoader, refusing aliases and merge keys (so the document cannot expand
    beyond its size) and duplicate keys (naming the key, its field path and both lines)."""
    import yaml

    merge = "tag:yaml.org,2002:merge"

    class StrictSafeLoader(yaml.SafeLoader):
        def compose_node(self, parent: Any, index: Any) -> Any:
            if self.check_event(yaml.AliasEvent):
                event = self.peek_event()
                raise yaml.composer.ComposerError(
                    None,
                    None,
                    f"YAML aliases (*{event.anchor}) are not accepted in scenario files",
                    event.start_mark,
                )
            return super().compose_node(parent, index)

        def construct_document(self, node: Any) -> Any:
            self._root = node
            return super().construct_document(node)

        def construct_mapping(self, node: Any, deep: bool = False) -> Any:
            first: dict[Any, int] = {}
            if isinstance(node, yaml.MappingNode):
                for key_node, _ in node.value:
                    if key_node.tag == merge:
                        raise yaml.constructor.ConstructorError(
                            None,
                            None,
                            "YAML merge keys (<<) are not accepted in scenario files",
                            key_node.start_mark,
                        )
                    key = self.construct_object(key_node, deep=True)
                    try:
                        seen = key in first
                    except TypeError:  # unhashable: the base class reports it
                        break
                    line = key_node.start_mark.line + 1
                    if seen:
                        path = _field_path(_node_path(getattr(self, "_root", None), node))
                        raise _DuplicateKey(path, key, (first[key], line))
                    first[key] = line
            return super().construct_mapping(node, deep)

    return StrictSafeLoader


def _node_path(root: Any, target: Any) -> list[Any]:
    """The field path from the YAML node ``root`` to the node ``target`` (iterative: the
    document may be deep)."""
    import yaml

    stack: list[tuple[Any, list[Any]]] = [(root, [])]
    while stack:
        node, path = stack.pop()
        if node is target:
            return path
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                label = k.value if isinstance(k, yaml.ScalarNode) else "?"
                stack.append((v, [*path, label]))
        elif isinstance(node, yaml.SequenceNode):
            stack.extend((v, [*path, i]) for i, v in enumerate(node.value))
    return []


class _Duplicated(dict):
    """A JSON object that held a key twice (the ``object_pairs_hook`` result); ``key`` is the
    first key seen twice. :func:`_json_duplicate` finds it and its field path."""

    key: Any = None


def _json_object(found: list[bool]) -> Any:
    """``json.loads``'s ``object_pairs_hook``: a dict, or a :class:`_Duplicated` marking a
    duplicate key (``found[0]`` set, so that the document is searched only then)."""

    def hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out = dict(pairs)
        if len(out) == len(pairs):
            return out
        seen: set[str] = set()
        marked = _Duplicated(out)
        for k, _ in pairs:
            if k in seen:
                marked.key = k
                break
            seen.add(k)
        found[0] = True
        return marked

    return hook


def _json_duplicate(doc: Any) -> _DuplicateKey | None:
    """The first object (in document order) with a duplicate key, or None (iterative)."""
    stack: list[tuple[Any, list[Any]]] = [(doc, [])]
    while stack:
        value, path = stack.pop()
        if isinstance(value, _Duplicated):
            return _DuplicateKey(_field_path(path), value.key)
        if isinstance(value, dict):
            stack.extend((v, [*path, k]) for k, v in reversed(list(value.items())))
        elif isinstance(value, list):
            stack.extend((v, [*path, i]) for i, v in reversed(list(enumerate(value))))
    return None


def _describe_mode(mode: int) -> str:
    for test, word in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return word
    return "not a regular file"


def _read_bounded(path: Path) -> bytes:
    """The bytes of the regular file ``path``, at most :data:`MAX_FILE_BYTES` of them.

    Opened with ``O_NONBLOCK`` (a FIFO without a writer does not block the open) and checked
    with ``fstat`` on the open descriptor (no race between the check and the read); the size is
    counted while reading, never taken from ``st_size``.

    Raises
    ------
    ValidationError
        Not a regular file (a FIFO, a device, a folder, a socket, a loop of symbolic links),
        or larger than :data:`MAX_FILE_BYTES`; the message names the file.
    OSError
        The file is missing or cannot be opened (its own type: ``FileNotFoundError``,
        ``PermissionError``).
    """
    flags = os.O_RDONLY
    for extra in ("O_NONBLOCK", "O_NOCTTY", "O_CLOEXEC", "O_BINARY"):
        flags |= getattr(os, extra, 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise ValidationError(
                f"{path}: not a regular file (a loop of symbolic links); scenario files must be "
                "regular files"
            ) from None
        raise
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValidationError(
                f"{path}: {_describe_mode(st.st_mode)}, not a regular file; scenario files must "
                "be regular files"
            )
        too_big = (
            f"{path}: the file has more than {MAX_FILE_BYTES} bytes; scenario files are limited "
            f"to {MAX_FILE_BYTES} bytes ({MAX_FILE_BYTES // 2**20} MiB)"
        )
        if st.st_size > MAX_FILE_BYTES:
            raise ValidationError(too_big)
        chunks, total = [], 0
        while True:
            chunk = os.read(fd, min(_CHUNK, MAX_FILE_BYTES + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > MAX_FILE_BYTES:
                raise ValidationError(too_big)
    finally:
        os.close(fd)
    return b"".join(chunks)


def _format(path: Path) -> str:
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ValidationError(
            f"{path}: unknown scenario file type {path.suffix!r}; use .yaml, .yml or .json"
        )
    return fmt


def load(path: str | os.PathLike[str]) -> Scenario:
    """Read a scenario from a YAML or JSON file.

    Parameters
    ----------
    path : str or path-like
        ``.yaml``, ``.yml`` or ``.json``.

    Returns
    -------
    Scenario

    Raises
    ------
    ValidationError
        The file does not parse, or its content is not a valid scenario; the message starts
        with the path and names the field.
    OSError
        The file cannot be read.
    """
    p = Path(path)
    fmt = _format(p)
    try:
        text = _read_bounded(p).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValidationError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    if fmt == "yaml":
        import yaml

        try:
            spec = yaml.load(text, Loader=_yaml_loader())  # a SafeLoader subclass
        except _DuplicateKey as exc:
            raise ValidationError(exc.message(p)) from None
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
            problem = getattr(exc, "problem", None) or str(exc)
            raise ValidationError(f"{p}: not valid YAML{where}: {problem}") from None
        except RecursionError:
            raise ValidationError(f"{p}: the YAML document is nested too deeply") from None
        except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
            raise ValidationError(f"{p}: not a valid YAML value: {exc}") from None
    else:
        found = [False]
        try:
            spec = json.loads(text, object_pairs_hook=_json_object(found))
        except json.JSONDecodeError as exc:
            raise ValidationError(
                f"{p}: not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}"
            ) from None
        except RecursionError:
            raise ValidationError(f"{p}: the JSON document is nested too deeply") from None
        except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
            raise ValidationError(f"{p}: not a valid JSON value: {exc}") from None
        dup = _json_duplicate(spec) if found[0] else None
        if dup is not None:
            raise ValidationError(dup.message(p))
    try:
        return from_dict(spec)
    except ValidationError as exc:
        raise type(exc)(f"{p}: {exc}") from None
    except RecursionError:
        raise ValidationError(f"{p}: the document is nested too deeply") from None


def save(scenario: Scenario, path: str | os.PathLike[str]) -> Path:
    """Write ``scenario`` to a YAML or JSON file (by extension) that :func:`load` reads back.

    Parameters
    ----------
    scenario : Scenario
    path : str or path-like
        ``.yaml``, ``.yml`` or ``.json``; parent folders are created.

    Returns
    -------
    Path
        The path written.
    """
    if not isinstance(scenario, Scenario):
        raise ValidationError(f"save: expected a Scenario; found {type(scenario).__name__}")
    p = Path(path)
    fmt = _format(p)
    try:
        spec: dict[str, Any] = to_dict(scenario)
    except ValidationError as exc:
        raise type(exc)(f"{p}: {exc}") from None
    if fmt == "yaml":
        import yaml

        text = yaml.safe_dump(spec, sort_keys=False, default_flow_style=None, width=100)
    else:
        text = json.dumps(spec, indent=2) + "\n"
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(exc.errno, f"cannot write {p}: {exc.strerror or exc}") from exc
    atomic_write_text(p, text)  # a full disk or a kill leaves the previous file intact
    return p
