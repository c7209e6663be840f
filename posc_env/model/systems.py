"""Positive linear agents and the consensus pattern: the plant data of the problem.

Agent i: ``x_i' = A_i x_i + B_i u_i + D_i d(t)``, ``y_i = C_i x_i`` with ``A_i`` Metzler and
``B_i, C_i, D_i >= 0`` (elementwise). Pattern: ``x_0' = A_0 x_0``, ``y_0 = C_0 x_0`` with ``A_0``
Metzler and no eigenvalue of negative real part (Assumption 1), ``C_0 >= 0``.

Everything is checked at construction; the matrices are stored as read-only float64 arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from posc_env.errors import ValidationError
from posc_env.files import check_name
from posc_env.validation import Array, as_matrix, check_metzler, check_nonnegative, check_shape

#: Eigenvalues of A0 with real part above ``-EIG_TOL`` count as "not negative".
EIG_TOL = 1e-9


def _frozen(a: Array) -> Array:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Agent:
    """One positive linear agent.

    Parameters
    ----------
    name : str
        Agent name, used in every message, as the PettingZoo agent id and in file names: it
        follows the package's name grammar (:func:`posc_env.files.check_name`: letters,
        digits, ``_ - .``, not starting with a dot, at most 64 characters), so ``../x``,
        ``/abs``, a NUL or a lone surrogate is refused here, before it can reach a path.
    A : (n, n) array_like
        State matrix, Metzler.
    B : (n, m) array_like
        Input matrix, nonnegative.
    C : (l, n) array_like
        Output matrix, nonnegative.
    D : (n, q) array_like
        Disturbance matrix, nonnegative.
    """

    name: str
    A: Array
    B: Array
    C: Array
    D: Array

    def __init__(self, name: str, A: Any, B: Any, C: Any, D: Any) -> None:
        check_name(name, "agent name")
        A_ = as_matrix(A, "A", name)
        check_metzler(A_, "A", name)
        n = A_.shape[0]
        B_ = as_matrix(B, "B", name)
        if B_.shape[0] == 1 and n > 1 and B_.shape[1] == n:
            B_ = B_.T  # a flat list [b1, ..., bn] for a single input is a column
        check_shape(B_, "B", (n, None), name, ("the order of A", ""))
        C_ = as_matrix(C, "C", name)
        check_shape(C_, "C", (None, n), name, ("", "the order of A"))
        D_ = as_matrix(D, "D", name)
        if D_.shape[0] == 1 and n > 1 and D_.shape[1] == n:
            D_ = D_.T
        check_shape(D_, "D", (n, None), name, ("the order of A", ""))
        for label, mat in (("B", B_), ("C", C_), ("D", D_)):
            check_nonnegative(mat, label, name)
        object.__setattr__(self, "name", name)
        for label, mat in (("A", A_), ("B", B_), ("C", C_), ("D", D_)):
            object.__setattr__(self, label, _frozen(mat))

    @property
    def n(self) -> int:
        """State dimension (order)."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Input dimension."""
        return self.B.shape[1]

    @property
    def l(self) -> int:
        """Output dimension."""
        return self.C.shape[0]

    @property
    def q(self) -> int:
        """Disturbance dimension."""
        return self.D.shape[1]

    def same_dynamics(self, other: Agent) -> bool:
        """True when both agents have identical (A, B, C, D): they share one design."""
        return all(
            np.array_equal(getattr(self, k), getattr(other, k)) for k in ("A", "B", "C", "D")
        )

    def __repr__(self) -> str:
        return f"Agent({self.name!r}, n={self.n}, m={self.m}, l={self.l}, q={self.q})"


@dataclass(frozen=True, eq=False)
class Pattern:
    """The consensus pattern ``x_0' = A_0 x_0``, ``y_0 = C_0 x_0``.

    Parameters
    ----------
    A0 : (n0, n0) array_like
        Metzler, with no eigenvalue of negative real part (Assumption 1).
    C0 : (l, n0) array_like
        Nonnegative.
    """

    A0: Array
    C0: Array
    eigenvalues: Array = field(repr=False)

    def __init__(self, A0: Any, C0: Any, where: str = "pattern") -> None:
        A0_ = as_matrix(A0, "A0", where)
        check_metzler(A0_, "A0", where)
        eig = np.linalg.eigvals(A0_)
        worst = eig[np.argmin(eig.real)]
        if worst.real < -EIG_TOL:
            raise ValidationError(
                f"{where}: A0 has an eigenvalue with negative real part ({_fmt_complex(worst)}); "
                "Assumption 1 requires none"
            )
        C0_ = as_matrix(C0, "C0", where)
        check_shape(C0_, "C0", (None, A0_.shape[0]), where, ("", "the order of A0"))
        check_nonnegative(C0_, "C0", where)
        object.__setattr__(self, "A0", _frozen(A0_))
        object.__setattr__(self, "C0", _frozen(C0_))
        object.__setattr__(self, "eigenvalues", eig)

    @property
    def n0(self) -> int:
        """Pattern order."""
        return self.A0.shape[0]

    @property
    def l(self) -> int:
        """Output dimension."""
        return self.C0.shape[0]


def check_agents(agents: tuple[Agent, ...], pattern: Pattern, where: str = "agents") -> None:
    """Common output and disturbance sizes, unique names, outputs sized like the pattern's."""
    if not agents:
        raise ValidationError(f"{where}: at least one agent is required")
    names = [a.name for a in agents]
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise ValidationError(f"{where}: agent name {name!r} is used twice")
        seen.add(name)
    first = agents[0]
    for a in agents:
        if a.l != pattern.l:
            raise ValidationError(
                f"{a.name}: C has {a.l} rows; expected {pattern.l} (the rows of C0)"
            )
        if a.q != first.q:
            raise ValidationError(
                f"{a.name}: D has {a.q} columns; expected {first.q} (the disturbance size "
                f"of {first.name})"
            )


def _fmt_complex(z: complex) -> str:
    if abs(z.imag) < 1e-12:
        return f"{z.real:g}"
    return f"{z.real:g}{z.imag:+g}j"
