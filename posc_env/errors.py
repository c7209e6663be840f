"""Exceptions raised by posc_env.

Every check in the package raises one of these. All subclass :class:`ValueError`, so callers
that only know "bad input" can catch that; a value of the wrong *type* (a string or a bool where
a number goes, a mapping where a matrix goes) raises :class:`InputTypeError`, which is also a
:class:`TypeError`. The message always says what is wrong and where (agent, matrix, entry, or
the field path of a ``from_dict`` spec).
"""

from __future__ import annotations


class ValidationError(ValueError):
    """Input that violates the model's requirements (shape, sign, Metzler, connectivity...)."""


class InputTypeError(ValidationError, TypeError):
    """A value of the wrong type: a string, bool, None or mapping where a number goes (see the
    type rule in :mod:`posc_env.validation`). Both a ``ValueError`` and a ``TypeError``."""


class DiscretisationError(ValidationError):
    """The exact discretisation of an agent or of the generator over a sampling period is not
    finite (the matrices are too stiff or too unstable for that period)."""


class DesignError(ValueError):
    """A controller design that is infeasible or fails its verification."""


class NonFiniteError(ValidationError):
    """A simulation that left float range: a state, observation or reward became NaN or
    infinite (an unstable agent, or values too large for the observation dtype). Raised by
    ``step`` with the agent and the time; the episode cannot continue (call ``reset``)."""
