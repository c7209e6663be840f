"""Designs do not depend on the problem's units.

A stable scalar agent (A = -1, B = 1) is well posed whatever the scale of C and D, yet used to
be refused ("does not hold in floating point" for D = 30 or C = 100, "infeasible" for 1e6,
"no solution" of the regulator equations for C = 1e-12). Now every such scale designs, and the
sampled design is the same controller in other units: the same K1, the same L C, and a gain
that scales with D and C.
"""

from __future__ import annotations

import numpy as np
import pytest

from posc_env import scenarios
from posc_env.control import design
from posc_env.model.systems import Agent

SCALES = [(1.0, 1.0), (1.0, 30.0), (100.0, 1.0), (1e6, 1.0), (1.0, 1e6), (1e-12, 1.0)]


def _scalar(c: float, d: float):
    base = scenarios.paper()
    return base.replace(
        agents=[Agent(a.name, [[-1.0]], [[1.0]], [[c]], [[d]]) for a in base.agents]
    )


@pytest.fixture(scope="module")
def unit_designs():
    sc = _scalar(1.0, 1.0)
    return {fb: design(sc, feedback=fb, dt=0.4, gamma=float("inf")) for fb in ("state", "output")}


@pytest.mark.parametrize(("c", "d"), SCALES)
@pytest.mark.parametrize("feedback", ["state", "output"])
def test_sampled_design_is_the_same_in_other_units(unit_designs, c, d, feedback):
    ref = unit_designs[feedback].agents["agent_1"]
    got = design(_scalar(c, d), feedback=feedback, dt=0.4, gamma=float("inf")).agents["agent_1"]
    np.testing.assert_allclose(got.K1, ref.K1, rtol=1e-6)
    if feedback == "output":
        np.testing.assert_allclose(got.K3 * c, ref.K3, rtol=1e-6)  # L C is unit-free
    assert got.certificate.l2_gain == pytest.approx(ref.certificate.l2_gain * c * d, rel=1e-6)


@pytest.mark.parametrize(("c", "d"), SCALES)
@pytest.mark.parametrize("feedback", ["state", "output"])
def test_continuous_design_builds_at_every_scale(c, d, feedback):
    g = design(_scalar(c, d), feedback=feedback, gamma=float("inf")).agents["agent_1"]
    np.testing.assert_allclose(g.K1, [[-1.0]])
    assert g.certificate.l2_gain > 0
