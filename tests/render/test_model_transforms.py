"""Constraint transforms (difftrans.render.constraints) as the models use them: round trips, ranges,
monotone ramps for any real input, simplex columns summing to 1."""

from __future__ import annotations

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

from difftrans.render.constraints import (  # noqa: E402
    Bounded,
    Constraint,
    MonotoneDecreasing,
    MonotoneIncreasing,
    Positive,
    Real,
    Simplex,
    Unit,
    count_params,
    to_constrained,
    to_unconstrained,
)
from tests.render import model_fixtures as F  # noqa: E402

SHAPE = (6, 3)
ALL = [Constraint(), Real(), Positive(), Positive(floor=1e-3), Bounded(-2.0, 5.0), Unit(),
       MonotoneDecreasing(), MonotoneDecreasing(unit=True), MonotoneIncreasing(), Simplex()]
U = hnp.arrays(np.float32, SHAPE, elements=st.floats(-60, 60, width=32))
U_MODERATE = hnp.arrays(np.float32, SHAPE, elements=st.floats(-4, 4, width=32))
settings.register_profile("model", max_examples=25, deadline=None, derandomize=True)


@pytest.mark.parametrize("c", ALL, ids=lambda c: repr(c))
def test_round_trip_inverse_of_forward(c):
    u = jnp.asarray(np.random.default_rng(0).uniform(-3, 3, SHAPE), jnp.float32)
    back = np.asarray(c.inverse(c.forward(u)))
    expect = np.asarray(u)
    if isinstance(c, Simplex):  # softmax forgets a shift per column
        expect = expect - expect.mean(axis=0, keepdims=True)
    np.testing.assert_allclose(back, expect, atol=2e-4, rtol=1e-4)


@pytest.mark.parametrize("c", ALL, ids=lambda c: repr(c))
def test_round_trip_forward_of_inverse(c):
    rng = np.random.default_rng(1)
    if isinstance(c, Simplex):
        x = rng.dirichlet(np.ones(SHAPE[0]), SHAPE[1]).T
    elif isinstance(c, MonotoneDecreasing):
        x = np.cumprod(np.concatenate([rng.uniform(0.1, 0.9 if c.unit else 3.0, (1, 3)),
                                       rng.uniform(0.2, 0.95, (5, 3))]), axis=0)
    elif isinstance(c, MonotoneIncreasing):
        x = np.cumsum(rng.uniform(0.01, 1.0, SHAPE), axis=0)
    elif isinstance(c, Bounded):
        x = rng.uniform(c.lo + 0.01 * (c.hi - c.lo), c.hi - 0.01 * (c.hi - c.lo), SHAPE)
    elif isinstance(c, Positive):
        x = c.floor + rng.uniform(0.01, 30.0, SHAPE)
    else:
        x = rng.normal(0, 10, SHAPE)
    np.testing.assert_allclose(np.asarray(c.forward(c.inverse(jnp.asarray(x, jnp.float32)))), x,
                               rtol=2e-4, atol=1e-5)


def test_descriptions_state_each_range():
    """A description names the constraint's own numbers, and two constraints that differ (other
    than Real, the base class's range) are told apart."""
    assert Bounded(-2.0, 5.0).describe() == "in (-2.0, 5.0)"
    assert Positive(floor=1e-3).describe() == "> 0.001"
    assert "≤ 1" in MonotoneDecreasing(unit=True).describe()
    assert "≤ 1" not in MonotoneDecreasing().describe()
    texts = [c.describe() for c in ALL if type(c) is not Constraint]
    assert len(set(texts)) == len(texts)


@settings(settings.get_profile("model"))
@given(u=U)
def test_ranges_for_any_real_input(u):
    u = jnp.asarray(u)
    assert np.all(np.asarray(Positive(floor=0.5).forward(u)) >= 0.5)
    b = np.asarray(Bounded(-2.0, 5.0).forward(u))
    assert np.all((b >= -2.0) & (b <= 5.0))
    x = np.asarray(Unit().forward(u))
    assert np.all((x >= 0) & (x <= 1))


@settings(settings.get_profile("model"))
@given(u=U)
def test_monotone_ramps_are_monotone_for_any_real_input(u):
    u = jnp.asarray(u)
    dec = np.asarray(MonotoneDecreasing().forward(u))
    assert np.all(np.isfinite(dec)) and np.all(dec >= 0)
    assert np.all(np.diff(dec, axis=0) <= 0)
    dec1 = np.asarray(MonotoneDecreasing(unit=True).forward(u))
    assert np.all(dec1 <= 1) and np.all(np.diff(dec1, axis=0) <= 0)
    inc = np.asarray(MonotoneIncreasing().forward(u))
    assert np.all(np.isfinite(inc)) and np.all(inc >= 0)
    assert np.all(np.diff(inc, axis=0) >= 0)


@settings(settings.get_profile("model"))
@given(u=U_MODERATE)
def test_monotone_ramps_are_strictly_monotone_for_moderate_input(u):
    u = jnp.asarray(u)
    assert np.all(np.diff(np.asarray(MonotoneDecreasing().forward(u)), axis=0) < 0)
    assert np.all(np.diff(np.asarray(MonotoneIncreasing().forward(u)), axis=0) > 0)


@settings(settings.get_profile("model"))
@given(u=U)
def test_simplex_columns_sum_to_one(u):
    w = np.asarray(Simplex().forward(jnp.asarray(u)))
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=0), 1.0, atol=1e-5)


def test_inverse_clamps_out_of_range_values_to_finite_numbers():
    bad = jnp.asarray([[-1.0, 0.0, 2.0]] * 4)
    for c in ALL:
        assert np.all(np.isfinite(np.asarray(c.inverse(bad)))), c


@pytest.mark.parametrize("config", list(F.CONFIGS))
def test_model_initial_guesses_survive_the_round_trip(config):
    """to_constrained(to_unconstrained(init)) == init: every initial guess lies inside its
    constraint (a guess outside would be silently moved on the first step of a fit)."""
    m = F.make(config)
    init = m.init(F.PRIOR)
    back = to_constrained(m.constraints, to_unconstrained(m.constraints, init))
    for x, y in zip(jax.tree.leaves(back), jax.tree.leaves(init), strict=True):
        # (flat ramp steps come back as steps of 1e-6: the inverse clamps steps to > 0)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-3, atol=2e-5)
    assert count_params(init) == m.n_params(F.PRIOR)


def test_gradients_of_the_transforms_are_finite_and_nonzero():
    u = jnp.asarray(np.random.default_rng(2).normal(0, 2, SHAPE), jnp.float32)
    w = jnp.arange(1.0, 19.0).reshape(SHAPE)
    for c in ALL:
        g = np.asarray(jax.grad(lambda x: jnp.sum(c.forward(x) * w))(u))  # noqa: B023
        assert np.all(np.isfinite(g)), c
        assert np.any(g != 0), c


@settings(settings.get_profile("model"))
@given(u=U)
def test_every_constraint_accepts_what_it_produces_and_the_ramps_refuse_a_wrong_step(u):
    """``Constraint.check`` (what a params document is validated with) accepts every value the
    constraint's transform makes, and the monotone ramps refuse a ramp stepping the other way."""
    for c in ALL:
        x = np.asarray(c.forward(jnp.asarray(u)), np.float64)
        assert c.check(x) is None, (c, x)
    up = np.linspace(0.1, 0.8, SHAPE[0])[:, None] * np.ones(SHAPE)
    assert MonotoneIncreasing().check(up) is None
    assert "must rise" in MonotoneIncreasing().check(up[::-1])
    assert MonotoneDecreasing().check(up[::-1]) is None
    assert "must fall" in MonotoneDecreasing().check(up)
    assert "first value must be <= 1" in MonotoneDecreasing(unit=True).check(2.0 * up[::-1])
