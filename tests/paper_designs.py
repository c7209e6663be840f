"""Designs of the paper scenario shared by the test files (computed once per process)."""

import functools

from posc_env.control import design, published_design
from posc_env.scenarios import paper


@functools.cache
def _cached(source, feedback):
    sc = paper()
    return design(sc, feedback=feedback) if source == "designed" else published_design(sc, feedback)


def make_design(scenario, source="designed", feedback="output"):
    """Gains for the paper scenario (``posc_env.control.design`` / ``published_design``), cached."""
    assert scenario.name == "paper"
    return _cached(source, feedback)
