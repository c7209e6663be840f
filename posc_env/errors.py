"""Exceptions raised by posc_env.

Every check in the package raises one of these. Both subclass :class:`ValueError`, so callers
that only know "bad input" can catch that; the message always says what is wrong and where
(agent, matrix, entry, or the field path of a ``from_dict`` spec).
"""

from __future__ import annotations


class ValidationError(ValueError):
    """Input that violates the model's requirements (shape, sign, Metzler, connectivity...)."""


class DesignError(ValueError):
    """A controller design that is infeasible or fails its verification."""
