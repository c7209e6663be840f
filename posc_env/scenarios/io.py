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

``.yaml`` / ``.yml`` files are read with PyYAML's safe loader *without aliases*: an anchor
(``&a``) and its aliases (``*a``) would let a file of a few hundred bytes expand into billions of
nodes (the "billion laughs"), so any alias is refused with the line it is on; a scenario file
never needs one. ``.json`` files are read with :mod:`json`. Files above :data:`MAX_FILE_BYTES`
and documents nested deeper than Python's recursion limit are refused too. Every
error names the file and the field: ``my.yaml: agents[2] (agent_3): B must be nonnegative;
B[1, 0] = -0.5 is negative``. What the format does not carry is not saved: a scenario's
``published`` design data, and callable disturbances (an error).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from posc_env.errors import ValidationError
from posc_env.model.scenario import Scenario
from posc_env.scenarios import from_dict, to_dict

__all__ = ["load", "save"]

FORMATS = {".yaml": "yaml", ".yml": "yaml", ".json": "json"}

#: Largest scenario file read (bytes). A scenario of 10,000 agents with 3x3 matrices is about
#: 2 MB in JSON; 64 MB leaves room for far more and bounds the parse.
MAX_FILE_BYTES = 64 * 2**20


def _yaml_loader() -> Any:
    """PyYAML's SafeLoader, refusing aliases (so the document cannot expand beyond its size)."""
    import yaml

    class NoAliasSafeLoader(yaml.SafeLoader):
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

    return NoAliasSafeLoader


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
    size = p.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ValidationError(
            f"{p}: the file has {size} bytes; scenario files are limited to {MAX_FILE_BYTES}"
        )
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ValidationError(f"{p}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    if fmt == "yaml":
        import yaml

        try:
            spec = yaml.load(text, Loader=_yaml_loader())  # a SafeLoader subclass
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
        try:
            spec = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValidationError(
                f"{p}: not valid JSON (line {exc.lineno}, column {exc.colno}): {exc.msg}"
            ) from None
        except RecursionError:
            raise ValidationError(f"{p}: the JSON document is nested too deeply") from None
        except ValueError as exc:  # e.g. an integer literal beyond Python's digit limit
            raise ValidationError(f"{p}: not a valid JSON value: {exc}") from None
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
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text, encoding="utf-8")
    return p
