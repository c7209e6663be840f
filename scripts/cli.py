"""The command lines of the project's scripts: options, one-line errors, signals, children.

``python -m train.ppo``, ``train.sac``, ``train.mappo``, ``train.tune``, ``train.rllib`` and
``baselines.compare`` each describe their options as a dataclass whose fields carry docstrings
(as CleanRL's scripts do with tyro); :func:`parse_args` turns ``--field-name value`` into it, with
the docstrings as help. ``python -m scripts.throughput`` builds its :class:`ArgumentParser` by hand.

Every option is checked before anything is done (the rule of every script):

* Each field's value goes through an argparse ``type``: the script's ``checks`` name one of
  :func:`integer`, :func:`real`, :func:`choice`, :func:`name` ... per field (a plain ``int`` or
  ``float`` field still refuses non-numbers, and ``nan``/``inf``). A refused value is one line
  on stderr naming the option, ``python -m train.ppo: error: argument --gamma: must be a number
  in [0, 1]; found '2' (see --help)``, and exit status 2.
* Checks that need several options or the file system (an output folder that cannot be
  written, :func:`check_writable`) raise :class:`~posc_env.errors.ValidationError` before
  the run; :func:`main` turns that into the same one line and exit status 2.

:func:`main` also gives every script the same end on signals and on failed writes: SIGINT
prints ``<prog>: interrupted`` (exit 130), SIGTERM ``<prog>: terminated`` (exit 143), an
:class:`OSError` (a full disk, a folder that vanished) one line naming the file (exit 1); each
raises through the script first, so its ``finally`` blocks remove what it had half made.

:class:`Children` runs child commands in their own process groups that end with this process:
on SIGINT, SIGTERM or any error the groups are killed; on this process's own death (even
SIGKILL) the kernel sends the direct children SIGTERM (``PR_SET_PDEATHSIG``, Linux) and a
guardian process kills the groups and removes the temporary folder.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import ctypes
import dataclasses
import inspect
import itertools
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from posc_env.errors import DesignError, ValidationError

#: Largest seed the scripts accept: numpy seeds must stay below 2**32, and a run adds offsets
#: (copy c gets seed + c, independent learner i seed + 1000 i).
SEED_MAX = 2**31 - 1


# --- option types ---------------------------------------------------------------------------------


class ArgumentParser(argparse.ArgumentParser):
    """:class:`argparse.ArgumentParser` whose errors are one line: ``<prog>: error: <message>
    (see --help)``, exit status 2 (argparse's own error prints the multi-line usage first).
    Abbreviated options (``--total 5`` for ``--total-timesteps``) are refused."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see --help)\n")


def _number(text: str, kind: type) -> Any:
    if kind is int:
        try:
            return int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer; found {text!r}") from None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number; found {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number; found {text!r}")
    return value


def _bounds(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {hi:g}"
    return ""


def _ranged(kind: type, lo: Any, hi: Any, lo_open: bool, hi_open: bool) -> Callable[[str], Any]:
    what = "an integer" if kind is int else "a number"
    where = _bounds(lo, hi, lo_open, hi_open)

    def convert(text: str) -> Any:
        value = _number(text, kind)
        low = lo is not None and (value <= lo if lo_open else value < lo)
        high = hi is not None and (value >= hi if hi_open else value > hi)
        if low or high:
            raise argparse.ArgumentTypeError(f"must be {what} {where}; found {text!r}")
        return value

    convert.__name__ = f"{kind.__name__} {where}".strip()
    return convert


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: an integer in ``[lo, hi]`` (either bound may be left open)."""
    return _ranged(int, lo, hi, False, False)


def real(
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
) -> Callable[[str], float]:
    """An argparse ``type``: a finite number in ``[lo, hi]``; ``lo_open``/``hi_open`` exclude
    the bound itself (``real(0, lo_open=True)``: positive)."""
    return _ranged(float, lo, hi, lo_open, hi_open)


#: An integer >= 1 (a count, a size, a budget).
positive_int = integer(1)
#: An integer >= 0.
nonnegative_int = integer(0)
#: A seed: 0 ... :data:`SEED_MAX`.
seed = integer(0, SEED_MAX)
#: A finite number > 0 (a rate, a scale).
positive_float = real(0, lo_open=True)
#: A finite number >= 0 (a weight that may be off).
nonnegative_float = real(0)
#: A number in [0, 1] (a discount, a GAE lambda).
unit_interval = real(0, 1)
#: A number in (0, 1] (a rate that must move: tau, a clipping coefficient).
fraction = real(0, 1, lo_open=True)


def choice(*options: str) -> Callable[[str], str]:
    """An argparse ``type``: one of ``options``."""

    def convert(text: str) -> str:
        if text not in options:
            shown = ", ".join(repr(o) for o in options)
            raise argparse.ArgumentTypeError(f"must be one of {shown}; found {text!r}")
        return text

    convert.__name__ = "choice"
    return convert


def name(allow_empty: bool = False) -> Callable[[str], str]:
    """An argparse ``type``: a name of :func:`posc_env.files.check_name`'s grammar (the empty
    string too with ``allow_empty``, for a field whose default is derived)."""
    from posc_env.files import check_name

    def convert(text: str) -> str:
        if allow_empty and text == "":
            return text
        try:
            return check_name(text, "the value")
        except ValidationError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    convert.__name__ = "name"
    return convert


def blas_threads(text: str) -> str:
    """An argparse ``type``: ``'default'`` or a thread count 1 ... 1024."""
    if text == "default":
        return text
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 1024:
        raise argparse.ArgumentTypeError(
            f"must be 'default' or an integer in [1, 1024]; found {text!r}"
        )
    return text


def integer_list(text: str) -> str:
    """An argparse ``type``: empty, or comma-separated positive integers (``'1,2,4'``)."""
    parts = [p.strip() for p in text.split(",")] if text.strip() else []
    if not all(p.isdigit() and int(p) >= 1 for p in parts):
        raise argparse.ArgumentTypeError(
            f"must be comma-separated positive integers such as '1,2,4'; found {text!r}"
        )
    return text


# --- dataclass options ----------------------------------------------------------------------------


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass (the string literal after each field, as tyro reads),
    its base classes' included: the classes of the MRO are read from the base up, so a field a
    subclass redeclares with a docstring of its own takes the subclass's."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is object or not dataclasses.is_dataclass(klass):
            continue
        docs.update(_own_field_docs(klass))
    return docs


def _own_field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings written in the body of ``cls`` itself."""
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


#: Key of a dataclass field's ``metadata``: the field's former names, still accepted as options
#: (``--n-envs`` for ``num_envs``) with a deprecation warning (:func:`renamed`).
DEPRECATED_NAMES = "deprecated_names"


def renamed(default: Any, *old: str) -> Any:
    """A dataclass field with ``default`` whose former names ``old`` (field names, such as
    ``"n_envs"``) stay accepted on the command line for one release: :func:`parse_args` adds
    ``--old-name`` beside ``--new-name``, and using it prints a one-line warning on stderr and
    raises a :class:`DeprecationWarning` (shown under ``-W default`` and in pytest).

    ::

        num_envs: int = cli.renamed(2, "n_envs")  # --num-envs, and --n-envs with a warning
    """
    return dataclasses.field(default=default, metadata={DEPRECATED_NAMES: tuple(old)})


class _Store(argparse.Action):
    """``store``, warning when the option is used by one of its deprecated names."""

    def __init__(self, *args: Any, deprecated: Sequence[str] = (), **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.deprecated = tuple(deprecated)

    def __call__(self, parser: Any, namespace: Any, values: Any, option_string: Any = None) -> None:
        if option_string in self.deprecated:
            new = self.option_strings[0]
            note = f"{option_string} is deprecated and goes in the next release; use {new}"
            print(f"{parser.prog}: warning: {note}", file=sys.stderr)
            warnings.warn(f"{parser.prog}: {note}", DeprecationWarning, stacklevel=2)
        setattr(namespace, self.dest, values)


def _bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected a boolean (true/false); found {text!r}")


def _plain(kind: Any) -> Callable[[str], Any]:
    """The type of a field no check names: booleans, finite floats, integers, strings."""
    if kind is bool:
        return _bool
    if kind is int:
        return integer()
    if kind is float:
        return real()
    return str


def parse_args(
    cls: type,
    argv: list[str] | None = None,
    description: str | None = None,
    prog: str | None = None,
    checks: dict[str, Callable[[str], Any]] | None = None,
) -> Any:
    """Parse ``--field-name value`` options into the dataclass ``cls`` (a tyro stand-in).

    Booleans take ``--flag`` (true), ``--flag true`` or ``--flag false``. The help shows each
    field's docstring and its default; a field whose default is the empty string documents its
    own default in its docstring. ``checks`` maps a field to its argparse ``type`` (this
    module's :func:`integer`, :func:`real`, :func:`choice` ...); the other fields get the
    plain type of their annotation (a float field refuses ``nan`` and ``inf``). Defaults are
    not checked (they are the script's own). An invalid value exits with status 2 and one line.
    """
    checks = checks or {}
    unknown = set(checks) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise TypeError(f"checks name fields {sorted(unknown)} that {cls.__name__} lacks")
    parser = ArgumentParser(prog=prog, description=description)
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        kind = f.type if isinstance(f.type, type) else eval(f.type)  # our own annotations
        conv = checks.get(f.name, _plain(kind))
        extra: dict[str, Any] = {"nargs": "?", "const": True} if kind is bool else {}
        text = docs.get(f.name, "")
        if f.default != "":
            text += f" (default: {f.default})"
        old = [flag(n) for n in f.metadata.get(DEPRECATED_NAMES, ())]
        parser.add_argument(
            flag(f.name),
            *old,
            action=_Store,
            deprecated=old,
            dest=f.name,
            type=conv,
            default=argparse.SUPPRESS,
            metavar=kind.__name__.upper() if isinstance(kind, type) else "VALUE",
            help=text.replace("%", "%%"),
            **extra,
        )
    return cls(**vars(parser.parse_args(argv)))


def flag(name: str) -> str:
    """The option of a field: ``--field-name`` for ``field_name``."""
    return "--" + name.replace("_", "-")


def given(argv: list[str], name: str) -> bool:
    """Whether ``--name`` (or ``--name=...``) appears in ``argv``."""
    option = flag(name)
    return any(a == option or a.startswith(option + "=") for a in argv)


# --- output folders -------------------------------------------------------------------------------


def check_writable(path: str | os.PathLike[str], option: str, kind: str = "folder") -> Path:
    """Refuse, before the run, an output that cannot be written: ``path`` (``kind``
    ``"folder"``: a folder to create or fill; ``"file"``: a file to create or replace) must be
    of that kind if it exists, and the nearest existing folder above it must be a writable
    folder on a writable file system.

    Raises
    ------
    ValidationError
        Naming ``option``, the path and why.
    """
    target = Path(path)
    if not str(path):
        raise ValidationError(f"{option} is empty; name a {kind}")
    if target.exists():
        if kind == "folder" and not target.is_dir():
            raise ValidationError(f"{option} {target} exists and is not a folder")
        if kind == "file" and target.is_dir():
            raise ValidationError(f"{option} {target} is a folder; name a file")
    probe = target if kind == "folder" else target.parent
    probe = probe if str(probe) else Path(".")
    while not probe.exists():  # the nearest existing folder above it (or a broken link)
        if probe.is_symlink():
            raise ValidationError(f"{option} {target}: {probe} is a broken symbolic link")
        probe = probe.parent
    why = None
    if not probe.is_dir():
        why = f"{probe} is not a folder"
    elif not os.access(probe, os.W_OK | os.X_OK):
        why = f"{probe} is not writable"
    elif os.statvfs(probe).f_flag & os.ST_RDONLY:
        why = f"{probe} is on a read-only file system"
    if why:
        raise ValidationError(f"{option} {target} cannot be written: {why}")
    return target


def save_figure(fig: Any, path: str | os.PathLike[str], dpi: int = 110) -> None:
    """A matplotlib figure as a PNG file, written atomically
    (:func:`posc_env.files.atomic_write`)."""
    from posc_env.files import atomic_write

    with atomic_write(path, "wb") as f:
        fig.savefig(f, format="png", dpi=dpi)


# --- running a script -----------------------------------------------------------------------------


class Terminated(BaseException):
    """Raised in the main thread by SIGTERM under :func:`main`, so cleanup runs."""


def _terminate(signum: int, frame: Any) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # once: a second one must not cut the cleanup
    raise Terminated()


def main(run: Callable[[list[str]], Any], prog: str, argv: list[str] | None = None) -> None:
    """Call ``run(argv)`` as a command: every failure becomes one line on stderr.

    * :class:`ValidationError` or :class:`DesignError` (an invalid option or input): exit 2.
    * :class:`OSError` (a write that failed; the message names the file): exit 1; a closed
      stdout (``| head``) ends quietly with exit 1.
    * SIGINT: ``<prog>: interrupted``, exit 130; SIGTERM: ``<prog>: terminated``, exit 143.
      SIGTERM raises :class:`Terminated` in ``run`` (while this call lasts; further SIGTERMs
      are ignored while it unwinds), so both signals unwind ``run`` and its ``finally`` blocks,
      :class:`Children` and :class:`train.common.RunFolder` included, before the exit.
    """
    old = signal.signal(signal.SIGTERM, _terminate)
    try:
        run(sys.argv[1:] if argv is None else argv)
    except (ValidationError, DesignError) as exc:
        _fail(prog, f"error: {exc}", 2)
    except KeyboardInterrupt:
        _fail(prog, "interrupted", 130)
    except Terminated:
        _fail(prog, "terminated", 143)
    except BrokenPipeError:  # the reader of stdout left (``| head``): end quietly
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(1) from None
    except OSError as exc:
        _fail(prog, f"error: {exc}", 1)
    except Exception as exc:  # a library that wrapped the signal (Ray: SystemError from it)
        signalled = _signal_cause(exc)
        if signalled is None:
            raise
        _fail(prog, *signalled)
    finally:
        signal.signal(signal.SIGTERM, old)


def _signal_cause(exc: BaseException) -> tuple[str, int] | None:
    """``("terminated", 143)`` / ``("interrupted", 130)`` if a signal's exception is in the
    chain of causes of ``exc``, else None."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, Terminated):
            return "terminated", 143
        if isinstance(exc, KeyboardInterrupt):
            return "interrupted", 130
        exc = exc.__cause__ or exc.__context__
    return None


def _fail(prog: str, message: str, code: int) -> None:
    print(f"{prog}: {' '.join(message.split())}", file=sys.stderr)
    raise SystemExit(code) from None


# --- children that end with their parent ----------------------------------------------------------

#: ``prctl(PR_SET_PDEATHSIG, ...)``'s option number (Linux).
PR_SET_PDEATHSIG = 1

#: The guardian: reads ``+pgid`` / ``-pgid`` / ``done`` lines from its stdin; at end of input
#: without ``done`` (its parent died) it ends the groups still listed and removes the folder.
_GUARDIAN = """
import os, shutil, signal, sys, time
groups, done = set(), False
for line in sys.stdin:
    line = line.strip()
    done = line == "done"
    if line[:1] in "+-" and line[1:].isdigit():
        (groups.add if line[0] == "+" else groups.discard)(int(line[1:]))
if not done:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for g in list(groups):
            try:
                os.killpg(g, sig)
            except ProcessLookupError:
                groups.discard(g)
        end = time.monotonic() + 5
        while groups and time.monotonic() < end:
            for g in list(groups):
                try:
                    os.killpg(g, 0)
                except ProcessLookupError:
                    groups.discard(g)
            time.sleep(0.05)
    if len(sys.argv) > 1:
        shutil.rmtree(sys.argv[1], ignore_errors=True)
"""


def _die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the child receive SIGTERM when this process dies (Linux)."""
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def setup() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the parent died before prctl took effect
            os._exit(143)

    return setup


class Children:
    """Child commands that end with this process, and an optional temporary folder.

    ::

        with cli.Children(temp_prefix="posc_quick_") as kids:
            kids.run([sys.executable, "-m", "train.mappo", "--save-dir", str(kids.folder / "m")])

    Each :meth:`run` starts the command in a process group of its own (``start_new_session``;
    the terminal's Ctrl-C reaches this process only) and waits for it. If the wait ends in an
    exception (SIGINT, SIGTERM under :func:`main`, any error) the group gets SIGTERM, then
    SIGKILL after ``grace`` seconds. On leaving the block the folder is removed. If this
    process dies without unwinding (SIGKILL, a crash), the children get SIGTERM from the kernel
    (``PR_SET_PDEATHSIG``) and a guardian process, which notices the end of its pipe from this
    process, kills the groups and removes the folder.
    """

    def __init__(self, temp_prefix: str | None = None, grace: float = 5.0) -> None:
        self.temp_prefix = temp_prefix
        self.grace = grace
        self.folder: Path | None = None
        self._guardian: subprocess.Popen | None = None
        self._lock = threading.Lock()  # run() may be called from several threads

    def __enter__(self) -> Children:
        if self.temp_prefix is not None:
            self.folder = Path(tempfile.mkdtemp(prefix=self.temp_prefix))
        self._guardian = subprocess.Popen(
            [sys.executable, "-c", _GUARDIAN, *([str(self.folder)] if self.folder else [])],
            stdin=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        return self

    def __exit__(self, *exc: Any) -> None:
        guardian, self._guardian = self._guardian, None
        if guardian is not None:
            with contextlib.suppress(OSError):
                guardian.stdin.write("done\n")  # type: ignore[union-attr]
                guardian.stdin.close()  # type: ignore[union-attr]
            with contextlib.suppress(subprocess.TimeoutExpired):
                guardian.wait(timeout=10)
        if self.folder is not None:
            shutil.rmtree(self.folder, ignore_errors=True)

    def _tell(self, line: str) -> None:
        if self._guardian is not None:
            with self._lock, contextlib.suppress(OSError):
                self._guardian.stdin.write(line + "\n")  # type: ignore[union-attr]
                self._guardian.stdin.flush()  # type: ignore[union-attr]

    def run(
        self,
        cmd: Sequence[str],
        cwd: str | os.PathLike[str] | None = None,
        capture: bool = False,
        timeout: float | None = None,
    ) -> subprocess.CompletedProcess:
        """Run ``cmd`` to its end in a group of its own (stdout/stderr captured as text with
        ``capture``); its :class:`subprocess.CompletedProcess`. After ``timeout`` seconds the
        group is ended and :class:`subprocess.TimeoutExpired` raised."""
        proc = subprocess.Popen(
            list(cmd),
            cwd=cwd,
            stdout=subprocess.PIPE if capture else None,
            stderr=subprocess.PIPE if capture else None,
            text=True,
            start_new_session=True,
            preexec_fn=_die_with_parent(),
        )
        self._tell(f"+{proc.pid}")
        try:
            out, err = proc.communicate(timeout=timeout)
        except BaseException:
            self._end(proc)
            raise
        finally:
            self._tell(f"-{proc.pid}")
        return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)

    def _end(self, proc: subprocess.Popen) -> None:
        """SIGTERM the child's group; SIGKILL to what is left of it after ``grace`` seconds."""
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=self.grace)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)  # the group outlives its leader while any member
        proc.wait()
