"""The command lines of the project's scripts: a dataclass of options, one-line errors.

``python -m train.ppo``, ``train.sac`` and ``baselines.compare`` each describe their options as a
dataclass whose fields carry docstrings (as CleanRL's scripts do with tyro); :func:`parse_args`
turns ``--field-name value`` into it, with the docstrings as help. :func:`main` runs a script's
``main`` and reports an invalid value as one line (``python -m train.ppo: error: dt must be
positive; found -1.0``) with exit status 2, instead of a traceback.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import sys
import textwrap
from collections.abc import Callable
from typing import Any

from posc_env.errors import DesignError, ValidationError


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass (the string literal after each field, as tyro reads)."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs: dict[str, str] = {}
    for node, nxt in itertools.pairwise(body):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean (true/false); found {text!r}")


def parse_args(
    cls: type,
    argv: list[str] | None = None,
    description: str | None = None,
    prog: str | None = None,
) -> Any:
    """Parse ``--field-name value`` options into the dataclass ``cls`` (a tyro stand-in).

    Booleans take ``--flag`` (true), ``--flag true`` or ``--flag false``. The help shows each
    field's docstring and its default; a field whose default is the empty string documents its
    own default in its docstring.
    """
    parser = argparse.ArgumentParser(prog=prog, description=description)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        kind = f.type if isinstance(f.type, type) else eval(f.type)  # our own annotations
        if kind is bool:
            conv: Any = _bool
        elif kind in (int, float, str):
            conv = kind
        else:
            conv = str
        extra: dict[str, Any] = {"nargs": "?", "const": True} if kind is bool else {}
        text = docs.get(f.name, "")
        if f.default != "":
            text += f" (default: {f.default})"
        parser.add_argument(
            "--" + f.name.replace("_", "-"),
            dest=f.name,
            type=conv,
            default=f.default,
            metavar=kind.__name__.upper() if isinstance(kind, type) else "VALUE",
            help=text.replace("%", "%%"),
            **extra,
        )
    return cls(**vars(parser.parse_args(argv)))


def given(argv: list[str], name: str) -> bool:
    """Whether ``--name`` (or ``--name=...``) appears in ``argv``."""
    flag = "--" + name.replace("_", "-")
    return any(a == flag or a.startswith(flag + "=") for a in argv)


def main(run: Callable[[list[str]], Any], prog: str, argv: list[str] | None = None) -> None:
    """Call ``run(argv)``; a :class:`ValidationError` or :class:`DesignError` becomes one line
    on stderr and exit status 2."""
    try:
        run(sys.argv[1:] if argv is None else argv)
    except (ValidationError, DesignError) as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
