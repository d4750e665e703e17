"""The one optimiser loop on quadratics with known minima: the best evaluated iterate is returned,
divergence and non-finite losses are reported as such, tiny budgets work, every optimiser agrees."""

from __future__ import annotations

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

from difftrans.fit.optimize import adam, lbfgs, leaf_jacobian, levenberg_marquardt

TARGET = jnp.array([1.0, -2.0, 0.5])


def quad(u, data):
    return jnp.sum((u["x"] - data) ** 2)


def resid(u, data):
    return u["x"] - data


def test_converges_to_the_minimum():
    for run in (lambda: adam(quad, {"x": jnp.zeros(3)}, TARGET, steps=400, lr=0.1, tol=1e-12),
                lambda: lbfgs(quad, {"x": jnp.zeros(3)}, TARGET, steps=50),
                lambda: levenberg_marquardt(resid, {"x": jnp.zeros(3)}, TARGET, steps=20)):
        r = run()
        np.testing.assert_allclose(np.asarray(r.u["x"]), np.asarray(TARGET), atol=1e-3)
        assert r.status in ("converged", "budget") and r.losses[r.best_step] == r.losses.min()


def test_a_runaway_learning_rate_is_reported_as_diverged_and_returns_the_best_iterate():
    r = adam(quad, {"x": jnp.zeros(3)}, TARGET, steps=60, lr=1e4, tol=0.0)
    assert r.status == "diverged" and not r.converged and r.reason
    assert r.best_loss == r.losses.min()
    # the returned parameters are the iterate whose loss is the best one (evaluated, not guessed)
    assert float(quad(r.u, TARGET)) == pytest.approx(r.best_loss, rel=1e-5)
    assert r.best_loss <= float(quad({"x": jnp.zeros(3)}, TARGET))


def test_a_non_finite_loss_stops_the_fit_with_the_reason():
    def bad(u, data):
        return jnp.where(u["x"][0] > 0.5, jnp.nan, jnp.sum((u["x"] - data) ** 2))

    r = adam(bad, {"x": jnp.zeros(3)}, TARGET, steps=200, lr=0.2, tol=0.0)
    assert r.status == "diverged" and "non-finite" in r.reason
    assert np.isfinite(r.losses).all() and float(r.u["x"][0]) <= 0.5


@pytest.mark.parametrize("steps", [1, 2, 3])
def test_tiny_budgets(steps):
    r = adam(quad, {"x": jnp.zeros(3)}, TARGET, steps=steps, lr=0.1)
    assert len(r.losses) == r.steps + 1 <= steps + 1 and np.isfinite(r.losses).all()


def test_the_leaf_by_leaf_jacobian_equals_the_flat_one_and_finite_differences():
    """Leaves of several shapes, an output coupling them nonlinearly: the columns come back in
    ``ravel_pytree``'s order (the LM loop's flat coordinates)."""
    tree = {"b": jnp.array([[0.3, -0.7], [1.1, 0.2]]), "a": jnp.array(0.8), "c": jnp.array([0.5, 2.0, -1.0])}

    def fn(t, data):
        return jnp.concatenate([jnp.sin(t["a"] * t["b"]).reshape(-1) * data,
                                t["c"] ** 2 * t["a"] + jnp.sum(t["b"])])

    flat, unravel = jax.flatten_util.ravel_pytree(tree)
    got = np.asarray(leaf_jacobian(fn, tree, 2.0))
    want = np.asarray(jax.jacfwd(lambda z: fn(unravel(z), 2.0))(flat))
    assert got.shape == (7, 8)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    h = 1e-3
    z = np.asarray(flat, np.float64)
    for j in range(z.size):
        e = np.zeros_like(z)
        e[j] = h
        fd = (np.asarray(fn(unravel(jnp.asarray(z + e, jnp.float32)), 2.0), np.float64)
              - np.asarray(fn(unravel(jnp.asarray(z - e, jnp.float32)), 2.0), np.float64)) / (2 * h)
        np.testing.assert_allclose(got[:, j], fd, atol=2e-3)
