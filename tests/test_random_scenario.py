"""Random feasible scenarios: the design succeeds and verifies for every seed."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from posc_env.control import check_assumptions, design, lemma1_bound
from posc_env.errors import ValidationError
from posc_env.random_scenario import random_scenario

FAST = settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow], database=None
)


def _check(sc, feedback):
    d = design(sc, feedback=feedback)
    assert list(d.agents) == sc.agent_names
    for g in d.agents.values():
        c = g.certificate
        assert c.l2_gain is not None and c.l2_gain <= sc.gamma
        assert c.margins["AK1_hurwitz"] > 0 and g.K2.min() >= 0 and (-g.K1).min() >= 0
    return d


@FAST
@given(seed=st.integers(0, 2**32 - 1), feedback=st.sampled_from(["output", "state"]))
def test_design_succeeds_single_output(seed, feedback):
    sc = random_scenario(6, seed, orders=(2, 3, 4), inputs=(1, 2))
    _check(sc, feedback)
    assert {a.m for a in sc.agents} <= {1, 2}


@FAST
@given(seed=st.integers(0, 2**32 - 1), feedback=st.sampled_from(["output", "state"]))
def test_design_succeeds_several_outputs_and_inputs(seed, feedback):
    sc = random_scenario(5, seed, orders=(2, 3, 5), inputs=(2, 3), l=2, q=2, n0=3)
    _check(sc, feedback)
    assert all(a.l == 2 and a.m >= 2 for a in sc.agents)


def test_structure_and_assumptions():
    sc = random_scenario(12, 7)
    types = sc.agent_types()
    assert len(types) == 6  # orders x inputs with m <= n
    assert {a.n for a in sc.agents} == {2, 3, 4} and {a.m for a in sc.agents} == {1, 2}
    rep = check_assumptions(sc)
    assert min(rep.lambda2) > 0
    assert sc.generator_gain >= lemma1_bound(sc.pattern.A0, sc.graphs)
    assert sc.w0.min() >= 0 and sc.w0.shape == (12, 2)
    A0 = sc.pattern.A0
    assert (A0 - np.diag(np.diag(A0))).min() >= 0
    assert np.linalg.eigvals(A0).real.min() >= -1e-12
    assert sc.switching.spec()["kind"] == "periodic" and len(sc.graphs) == 2


def test_deterministic_and_seeded():
    a, b, c = random_scenario(10, 3), random_scenario(10, 3), random_scenario(10, 4)
    for x, y in zip(a.agents, b.agents, strict=True):
        assert x.same_dynamics(y)
    np.testing.assert_array_equal(a.pattern.A0, b.pattern.A0)
    assert [g.edges for g in a.graphs] == [g.edges for g in b.graphs]
    assert any(not x.same_dynamics(y) for x, y in zip(a.agents, c.agents, strict=True))


def test_large_scenario_designs_fast():
    sc = random_scenario(1000, 0, n_types=3)
    d = design(sc)
    assert len(d.info["types"]) == 3 and len(d.agents) == 1000


def test_bad_sizes():
    with pytest.raises(ValidationError, match=r"no \(order, inputs\) pair with l = 3"):
        random_scenario(4, 0, orders=(2,), inputs=(1, 2), l=3)
    with pytest.raises(ValidationError, match=r"n_agents must be a positive integer"):
        random_scenario(0, 0)
    with pytest.raises(ValidationError, match=r"n_types must be in 1\.\.4"):
        random_scenario(4, 0, n_types=5)
