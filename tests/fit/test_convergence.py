"""The fitter reaches each family's optimum: the optimisers against independent solvers (NumPy,
SciPy), the ``lab`` loss against colour-science, the linear models' image Jacobian against the
model itself, and whole fits on tiny Mitsuba renders — a fit never ends above its best start,
and a family fitted on a light and scored on an independent render of that light is never worse
than the Lambert it contains (skin and a high-albedo medium)."""

from __future__ import annotations

import functools

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from difftrans import metrics
from difftrans.fit.fitting import FitConfig, fit_model, prepare_data
from difftrans.fit.losses import encoded_targets, image_loss, lab, soft_clip
from difftrans.fit.optimize import lbfgsb, levenberg_marquardt, lm_loop
from difftrans.fit.solve import batch, objectives
from difftrans.passes import PassOptions
from difftrans.render.constraints import box_bounds, from_box, to_box
from difftrans.render.registry import MODELS, make_model
from tests.render import model_fixtures as F

TARGET = jnp.array([1.0, -2.0, 0.5])


# ---- optimisers against independent solvers -------------------------------------------------


def test_lm_and_lbfgsb_stop_on_the_bounds_of_a_box():
    """min |x − t|² on [0, 0.8]³: the clipped target (the analytic solution), to the resolution a
    float32 loss of 4.04 leaves (a free coordinate 1e-4 off changes it by 1e-8)."""
    lo, hi = {"x": jnp.zeros(3)}, {"x": jnp.full(3, 0.8)}
    want = np.clip(np.asarray(TARGET), 0.0, 0.8)
    r = levenberg_marquardt(lambda z, t: z["x"] - t, {"x": jnp.full(3, 0.4)}, TARGET,
                            bounds=(lo, hi), steps=30)
    np.testing.assert_allclose(np.asarray(r.u["x"]), want, atol=3e-4)
    assert r.converged and r.coords == "box" and r.best_loss == pytest.approx(4.04, rel=1e-6)
    q = lbfgsb(lambda z, t: jnp.sum((z["x"] - t) ** 2), {"x": jnp.full(3, 0.4)}, TARGET, (lo, hi),
               steps=50, tol=1e-9)
    np.testing.assert_allclose(np.asarray(q.u["x"]), want, atol=1e-4)


def _least_squares(a, b):
    """``lm_loop``'s kernels for ‖a z − b‖²: (JᵀJ, Jᵀr, Σ r²) and Σ r²."""
    def linearise(z):
        r = a @ z - b
        return a.T @ a, a.T @ r, float(r @ r)

    def value(z):
        r = a @ z - b
        return float(r @ r)

    return linearise, value


def test_lm_loop_solves_a_bounded_linear_least_squares_problem_as_scipy():
    """A random 40 × 6 problem with bounds that bind: the loop's answer is scipy's lsq_linear's."""
    rng = np.random.default_rng(0)
    a = rng.normal(size=(40, 6))
    b = rng.normal(size=40) + a @ np.array([2.0, -1.0, 0.5, 3.0, 0.0, -2.0])
    lo, hi = np.full(6, -1.0), np.full(6, 1.5)
    want = lsq_linear(a, b, bounds=(lo, hi), tol=1e-12).x
    linearise, value = _least_squares(a, b)
    res = lm_loop(linearise, value, jnp.zeros(6), bounds=(jnp.asarray(lo), jnp.asarray(hi)), steps=50,
                  tol=1e-10)
    np.testing.assert_allclose(np.asarray(res.u), want, atol=1e-4)
    assert res.converged and res.losses[res.best_step] == res.losses.min()


def test_lm_loop_solves_independent_blocks_apart_with_scipys_answer(monkeypatch):
    """Three uncoupled bounded least-squares problems in one 30-coordinate vector (a table per
    colour channel): the Gauss-Newton matrix splits into its three blocks (found as scipy's
    connected components), the block solves reach scipy's lsq_linear answer, and the dense
    path (blocks switched off) takes the same iterates."""
    from scipy.sparse.csgraph import connected_components

    import difftrans.fit.optimize as opt

    rng = np.random.default_rng(1)
    n, k = 30, 3
    a = np.zeros((120, n))
    for c in range(k):  # each block's rows read only its own coordinates, sparsely
        cols = np.arange(c, n, k)
        a[40 * c:40 * (c + 1), cols] = rng.normal(size=(40, cols.size)) * (rng.random((40, cols.size)) < 0.4)
    b = rng.normal(size=120) + a @ rng.normal(scale=2.0, size=n)
    lo, hi = np.full(n, -1.0), np.full(n, 1.5)
    want = lsq_linear(a, b, bounds=(lo, hi), tol=1e-12).x
    h = a.T @ a
    blocks = opt._blocks(h)
    n_comp, labels = connected_components(h != 0, directed=False)
    assert len(blocks) == n_comp == k
    assert sorted(sorted(b.tolist()) for b in blocks) == sorted(
        np.flatnonzero(labels == c).tolist() for c in range(n_comp))
    assert opt._same_blocks(h, blocks) and not opt._same_blocks(h + 1e-3, blocks)
    assert opt._blocks(np.ones((n, n))) is None
    linearise, value = _least_squares(a, b)

    def solve():
        return lm_loop(linearise, value, jnp.zeros(n), bounds=(jnp.asarray(lo), jnp.asarray(hi)),
                       steps=60, tol=1e-10)

    res = solve()
    np.testing.assert_allclose(np.asarray(res.u), want, atol=1e-4)
    monkeypatch.setattr(opt, "_blocks", lambda h: None)
    dense = solve()
    np.testing.assert_allclose(np.asarray(res.u), np.asarray(dense.u), atol=1e-6)
    np.testing.assert_allclose(res.losses, dense.losses, rtol=1e-9)


def test_the_step_budget_is_a_cap_not_a_schedule():
    """A converged fit is the same fit under three times the cap."""
    res = lambda z, t: jnp.stack([z["x"][0] - t[0], 3.0 * (z["x"][1] ** 2 - 1.0), z["x"][2] - t[2]])  # noqa: E731
    one = levenberg_marquardt(res, {"x": jnp.array([0.0, 2.0, 0.0])}, TARGET, steps=40)
    three = levenberg_marquardt(res, {"x": jnp.array([0.0, 2.0, 0.0])}, TARGET, steps=120)
    assert one.converged and one.steps < 40
    np.testing.assert_allclose(np.asarray(one.u["x"]), np.asarray(three.u["x"]), atol=1e-6)


# ---- the score's loss -----------------------------------------------------------------------


def test_lab_matches_colour_science_below_the_clip():
    rng = np.random.default_rng(1)
    rgb = rng.uniform(0.0, 0.85, size=(200, 3)).astype(np.float32)
    rgb[:10] = rng.uniform(0.0, 0.002, size=(10, 3))  # CIE's linear segment near black
    want = metrics.linear_srgb_to_lab(rgb.astype(np.float64))
    got = np.asarray(lab(soft_clip(jnp.asarray(rgb))))
    np.testing.assert_allclose(got, want, atol=2e-3)


def test_the_lab_loss_is_the_dual_buffer_product_of_the_halves():
    """loss = mean over pixels of ⟨f(m) − f(a), f(m) − f(b)⟩ (computed here directly)."""
    rng = np.random.default_rng(2)
    m, a, b = (rng.uniform(0.05, 0.7, size=(2, 5, 4, 3)).astype(np.float32) for _ in range(3))
    w = rng.uniform(0.0, 1.0, size=(5, 4)).astype(np.float32)
    k = jnp.asarray([1.2, 0.8], jnp.float32)
    enc, offset = encoded_targets(None, "lab", k, (a, b), w)
    got = float(image_loss(jnp.asarray(m), enc, w, "lab", k, encoded=True, offset=offset))
    f = lambda x, kk: metrics.linear_srgb_to_lab(np.clip(x * kk, 0, 1).astype(np.float64))  # noqa: E731
    dots = [np.sum((f(m[i], k[i]) - f(a[i], k[i])) * (f(m[i], k[i]) - f(b[i], k[i])), -1) for i in range(2)]
    want = float(np.sum([w * d for d in dots]) / (2 * w.sum()))
    assert got == pytest.approx(want, rel=2e-3, abs=2e-3)


# ---- linear models --------------------------------------------------------------------------


def _linear_models():
    out = {}
    for name in MODELS:
        try:
            m = make_model(name, F.PRIOR)
        except (TypeError, ValueError):  # a model that needs options the defaults lack
            continue
        if m.linear and m.key not in {x.key for x in out.values()}:
            out[name] = m
    return out


LINEAR = _linear_models()


def test_some_registered_models_are_linear():
    assert {"lambert", "lut"} <= set(LINEAR)


@pytest.mark.parametrize("name", sorted(LINEAR))
def test_a_linear_model_renders_an_affine_function_of_its_box_coordinates(name):
    """m((z1 + z2)/2) = (m(z1) + m(z2))/2 and m(2 z1 − z2)… at random in-bounds coordinates: the
    declaration :attr:`Term.linear` that the linear fit relies on."""
    model = LINEAR[name]
    buffers, lights = F.random_case(seed=4, h=12, w=12, kind=("point", "directional"), n_lights=2)
    cons = model.constraints
    p0 = model.init(F.PRIOR)
    z0 = to_box(cons, p0)
    flat, unravel = jax.flatten_util.ravel_pytree(z0)
    lo, _ = (jax.flatten_util.ravel_pytree(b)[0] for b in box_bounds(cons, p0))
    rng = np.random.default_rng(5)
    z1, z2 = (np.maximum(np.asarray(flat) * rng.uniform(0.5, 1.5, flat.shape) + rng.uniform(0, 0.2, flat.shape),
                         np.asarray(lo)) for _ in range(2))
    render = jax.jit(lambda z: model.render_lights(from_box(cons, unravel(z)), buffers, lights))
    i1, i2, mid = (np.asarray(render(jnp.asarray(z, jnp.float32))) for z in (z1, z2, 0.5 * (z1 + z2)))
    peak = max(np.abs(i1).max(), np.abs(i2).max(), 1e-6)
    assert np.abs(mid - 0.5 * (i1 + i2)).max() <= 1e-5 * peak


# ---- whole fits on tiny Mitsuba renders -----------------------------------------------------


@functools.cache
def _data(material: str):
    """Two lights (front and back) of the skin sphere at 16², the material replaced, training
    halves and scoring references rendered independently at 256 spp."""
    from difftrans.materials import preset
    from tests.scenes import tiny

    sc = tiny("skin_sphere", (16, 16))
    names = [lt.name for lt in sc.lights]
    sc = sc.with_lights([sc.lights[0], sc.lights[len(names) // 2]])
    if material != sc.material.name:
        sc = sc.with_material(preset(material))
    models = {n: make_model(n) for n in _FAMILIES}
    passes = frozenset().union(*(m.passes for m in models.values()))
    cfg = FitConfig(spp=256, score_spp=256, adaptive=False, folds=2, steps=100, pass_spp=64,
                    passes=PassOptions(shadow_resolution=64, uv_resolution=32))
    return prepare_data(sc, passes, cfg), cfg


def _object_families():
    return sorted(n for n, spec in MODELS.items() if spec.scene_kind == "object")


_FAMILIES = _object_families()


@pytest.mark.slow
@pytest.mark.parametrize("material", ["skin1", "wholemilk"])
def test_a_family_fitted_on_a_light_is_never_worse_than_lambert_on_a_noisy_copy(material):
    data, cfg = _data(material)
    light = data.fit_lights[0]
    one = data.subset((light,))
    lam = fit_model(make_model("lambert", data.prior), one, cfg, final=False)
    e_lam = float(lam.scores.sums["d_lab"].mean())
    worse = {}
    for name in _FAMILIES:
        model = make_model(name, data.prior)
        fit = fit_model(model, one, cfg, final=False)
        res = fit.fold_results[0]
        # a fit never ends above its best start
        starts = res.extra["starts"]["start_losses"]
        assert res.best_loss <= min(starts) + 1e-6 * max(abs(min(starts)), 1.0), name
        e = float(fit.scores.sums["d_lab"].mean())
        if e > e_lam * 1.01 + 1e-6:
            worse[name] = (e, e_lam)
    assert not worse, f"worse than Lambert on an independent render of the fitted light: {worse}"


def test_fit_help_names_every_optimizer_and_loss_and_says_how_a_fit_stops():
    from typer.testing import CliRunner

    from difftrans import cli
    from difftrans.fit.losses import LOSSES
    from difftrans.fit.optimize import OPTIMIZERS

    out = CliRunner().invoke(cli.app, ["fit", "--help"], env={"COLUMNS": "400", "TERM": "dumb"}).output
    text = " ".join(out.replace("│", " ").split())
    for name in OPTIMIZERS + LOSSES:
        assert name in text, name
    for phrase in ("convergence test", "parent", "--no-nest", "best start"):
        assert phrase in text, phrase


@pytest.mark.parametrize("loss", ["log", "lab"])
def test_the_linear_fit_sees_the_same_loss_and_gradient_as_the_objective(tiny_scene, loss):
    """:mod:`difftrans.fit.linear`'s (H, g, S) at a random point: S = Σ r² of
    :func:`~difftrans.fit.solve.objectives` and g = ½ ∇(Σ r²) by JAX autodiff of the render."""
    from difftrans.fit import linear as LIN
    from difftrans.fit.fitting import synthetic_data
    from difftrans.render import prior_from_scene

    sc = tiny_scene("skin_sphere", (16, 16))
    sc = sc.with_lights(sc.lights[:4], heldout=[sc.lights[3].name])
    prior = prior_from_scene(sc)
    model = make_model("lut", prior, table_size=(6, 3), shadows=False)
    cfg = FitConfig(loss=loss, passes=PassOptions(shadow_resolution=64, uv_resolution=32))
    truth = model.init(prior)
    truth = {"vlut": truth["vlut"]._replace(table=truth["vlut"].table * jnp.linspace(0.6, 1.4, 3)[None, :, None])}
    data = synthetic_data(sc, model, truth, cfg)
    lights = data.fit_lights[:2]
    jd = batch(data, loss, lights)
    linearise, _ = LIN.linear_problem(model, LIN.image_jacobian(model, data), jd, loss)
    objective, residual_fn = objectives(model, loss, 0.0, "box")
    z0 = to_box(model.constraints, model.init(prior))
    flat, unravel = jax.flatten_util.ravel_pytree(z0)
    z = np.asarray(flat) * np.random.default_rng(7).uniform(0.7, 1.3, flat.shape)
    h, g, s = linearise(z)
    jac = np.asarray(jax.jacfwd(lambda x: residual_fn(unravel(x), jd))(jnp.asarray(z, jnp.float32)),
                     np.float64)
    np.testing.assert_allclose(h, jac.T @ jac, rtol=2e-3, atol=2e-4 * np.abs(jac.T @ jac).max())
    want_s = float(objective(unravel(jnp.asarray(z, jnp.float32)), jd)) + float(jd.offset)
    want_g = 0.5 * np.asarray(jax.flatten_util.ravel_pytree(
        jax.grad(objective)(unravel(jnp.asarray(z, jnp.float32)), jd))[0])
    assert s == pytest.approx(want_s, rel=1e-4)
    np.testing.assert_allclose(g, want_g, rtol=2e-3, atol=2e-4 * np.abs(want_g).max())


@pytest.mark.parametrize("pairs", [None, 0])
def test_the_weighted_gram_matrix_of_a_sparse_jacobian(monkeypatch, pairs):
    """``_weighted_gram(A)(w)`` = Aᵀ diag(w) A computed densely by NumPy, with the pair list and
    through its fallback (``GRAM_PAIRS`` = 0), on rows of 0 to 5 entries and repeated columns."""
    import scipy.sparse as sp

    from difftrans.fit import linear as LIN

    if pairs is not None:
        monkeypatch.setattr(LIN, "GRAM_PAIRS", pairs)
    rng = np.random.default_rng(3)
    dense = np.zeros((200, 17))
    for r in range(200):
        cols = rng.choice(17, size=rng.integers(0, 6), replace=False)
        dense[r, cols] = rng.normal(size=cols.size)
    w = rng.uniform(0.0, 2.0, 200)
    got = LIN._weighted_gram(sp.csr_matrix(dense))(w)
    np.testing.assert_allclose(got, dense.T @ (w[:, None] * dense), rtol=1e-12, atol=1e-12)
    assert not LIN._weighted_gram(sp.csr_matrix((5, 4)))(np.ones(5)).any()

