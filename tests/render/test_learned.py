"""The learned network term against independent references: its MLP against a NumPy one, each
light quantity it weights against the term kind (or formula) that computes that light on its
own, its scaling with the light, its weight decay. (jit = eager, vmap = loop, gradients and the
GL check run on it through tests/configs.py like every kind.)"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from difftrans.render import learned
from difftrans.render.model import prior_from_scene
from difftrans.render.registry import make_model


@functools.cache
def _case():
    from difftrans.passes import PassOptions, build_inputs
    from tests.scenes import tiny

    sc = tiny("skin_sphere", (16, 16), n_lights=2)
    prior = prior_from_scene(sc)
    model = make_model("learned", prior, n_blur=2, width=8)
    inputs = build_inputs(sc, model.passes | {"shadow_map"}, PassOptions(shadow_resolution=64,
                                                                         uv_resolution=64))
    return prior, model, inputs


def _only(term, share: int, falloff=5.0):
    """Parameters at which the network passes light quantity ``share`` through with weight 1 and
    switches every other off (output weights 0; softplus(b) = 1 for that share)."""
    o = term.options
    nq = learned.n_quantities(o["n_blur"])
    p = term.init(_case()[0])
    b = np.full((nq, 3), -30.0)
    b[share] = np.log(np.expm1(1.0))
    return p._replace(w_out=jnp.zeros_like(p.w_out), b_out=jnp.asarray(b.reshape(-1), jnp.float32),
                      falloff=jnp.full(3, falloff, jnp.float32))


def test_network_matches_numpy():
    rng = np.random.default_rng(0)
    for depth in (1, 3):
        t = learned.learned_term(width=5, depth=depth, n_blur=2)
        p = jax.tree.map(lambda s: jnp.asarray(rng.normal(size=s.shape), jnp.float32), t.shapes())
        f = rng.normal(size=(7, learned.n_features(2))).astype(np.float32)
        h = np.tanh(f @ np.asarray(p.w_in, np.float64) + np.asarray(p.b_in))
        for i in range(depth - 1):
            h = np.tanh(h @ np.asarray(p.w_hid[i], np.float64) + np.asarray(p.b_hid[i]))
        want = h @ np.asarray(p.w_out, np.float64) + np.asarray(p.b_out)
        np.testing.assert_allclose(np.asarray(learned.network(p, jnp.asarray(f))), want, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("k", [0, 1])
def test_a_blurred_share_is_texture_space_diffusion(k):
    """Share 1 + k alone is (1/π)·B_k(uv): tsd's Gaussian term (albedo 1, σ = σ_k, no sharp mix)."""
    prior, model, inputs = _case()
    term = model.terms[0]
    sigma = learned.blur_sigmas(term.options["blur_mm"], term.options["n_blur"])[k]
    tsd = make_model("tsd", prior, kernel="gauss", mix=False)
    pt = tsd.init(prior)
    pt = {n: v._replace(albedo=jnp.ones(3, jnp.float32), sigma=jnp.full(3, sigma, jnp.float32))
          for n, v in pt.items()}
    got = np.asarray(model.render_lights({term.name: _only(term, 1 + k)}, inputs.buffers, inputs.lights))
    want = np.asarray(tsd.render_lights(pt, inputs.buffers, inputs.lights))
    assert want.max() > 0
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6 * want.max())


def test_the_sharp_share_is_lambert_the_through_share_follows_the_depth_map_and_the_last_is_e():
    from difftrans.render import shadowmap
    from difftrans.render.lights import incident

    prior, model, inputs = _case()
    term = model.terms[0]
    lam = make_model("lambert", prior)
    pl = {n: v._replace(albedo=jnp.ones(3, jnp.float32)) for n, v in lam.init(prior).items()}
    got = np.asarray(model.render_lights({term.name: _only(term, 0)}, inputs.buffers, inputs.lights))
    want = np.asarray(lam.render_lights(pl, inputs.buffers, inputs.lights))
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6 * want.max())
    # the through share: E·exp(−t/ℓ)/π with t the depth-map thickness (supersample 1 here)
    ell = np.array([2.0, 4.0, 8.0])
    p = _only(term, term.options["n_blur"] + 1)._replace(falloff=jnp.asarray(ell, jnp.float32))
    got = np.asarray(model.render_lights({term.name: p}, inputs.buffers, inputs.lights))
    s = inputs.buffers.screen
    assert int(s.supersample) == 1
    for i in range(got.shape[0]):
        lt = jax.tree.map(lambda x, i=i: x[i], inputs.lights)
        _, e, _ = incident(lt.light, s.position)
        t = np.asarray(shadowmap.depth_thickness(lt.depth_map, s.position, term.options["bias"]), np.float64)
        ref = np.asarray(s.mask)[..., None] * np.asarray(e) * np.exp(-t[..., None] / ell) / np.pi
        np.testing.assert_allclose(got[i], ref, rtol=1e-4, atol=1e-6 * ref.max())
    # the irradiance share: E/π everywhere on the object, neither cosine-weighted nor shadowed
    p = _only(term, term.options["n_blur"] + 2)
    got = np.asarray(model.render_lights({term.name: p}, inputs.buffers, inputs.lights))
    for i in range(got.shape[0]):
        lt = jax.tree.map(lambda x, i=i: x[i], inputs.lights)
        _, e, _ = incident(lt.light, s.position)
        ref = np.asarray(s.mask)[..., None] * np.asarray(e) / np.pi
        np.testing.assert_allclose(got[i], ref, rtol=1e-4, atol=1e-6 * ref.max())


def test_the_image_scales_with_the_light():
    prior, model, inputs = _case()
    p = model.init(prior)
    p = {n: v._replace(w_out=v.w_out * 20.0) for n, v in p.items()}  # a non-trivial network
    one = np.asarray(model.render_lights(p, inputs.buffers, inputs.lights))
    lights = dataclasses.replace(inputs.lights, light=inputs.lights.light._replace(
        intensity=inputs.lights.light.intensity * 3.0))
    three = np.asarray(model.render_lights(p, inputs.buffers, lights))
    assert one.max() > 0
    np.testing.assert_allclose(three, 3.0 * one, rtol=1e-4, atol=1e-7 * one.max())


def test_weight_decay_is_the_mean_square_of_the_weights_only():
    t = learned.learned_term(width=3, depth=2, n_blur=1, smooth_decay=0.25)
    rng = np.random.default_rng(1)
    p = jax.tree.map(lambda s: jnp.asarray(rng.normal(size=s.shape), jnp.float32), t.shapes())
    w = np.concatenate([np.asarray(x, np.float64).ravel() for x in (p.w_in, p.w_hid, p.w_out)])
    assert float(jnp.sum(t.penalty(p) ** 2)) == pytest.approx(0.25 * np.mean(w**2), rel=1e-5)
    # biases and the falloff are free
    q = p._replace(b_in=p.b_in + 5.0, b_out=p.b_out - 3.0, falloff=p.falloff * 2.0)
    np.testing.assert_allclose(np.asarray(t.penalty(q)), np.asarray(t.penalty(p)))
    assert learned.learned_term(smooth_decay=0.0).penalty is None


def test_the_log_encoding_spreads_the_relative_blurred_light():
    """``relative=log``: the blurred-light inputs are ln(1e-3 + B/E)/3 of the ratio inputs (what
    the shader writes), every other input unchanged; a dark texel reads ≈ −2.3, not 0."""
    rng = np.random.default_rng(2)
    k, hw = 2, (3, 4)
    e = jnp.asarray(rng.uniform(0.5, 2.0, hw + (3,)), jnp.float32)
    blurred = rng.uniform(0.0, 1.5, hw + (k, 3)) * np.asarray(e)[..., None, :]
    blurred[0, 0] = 0.0  # a texel no blurred light reaches
    q = jnp.concatenate([jnp.zeros(hw + (1, 3)), jnp.asarray(blurred, jnp.float32),
                         jnp.zeros(hw + (2, 3))], axis=-2)
    _, _, inputs = _case()
    s = inputs.buffers.screen  # the first 3 x 4 pixels' geometry
    crop = jax.tree.map(lambda x: x[:3, :4] if getattr(x, "ndim", 0) >= 2 else x, inputs.buffers)
    sh = type("Sh", (), {"n_dot_l": jnp.zeros(hw + (1,)), "wi": s.normal[:3, :4],
                         "irradiance": e})()
    vis, t = jnp.ones(hw + (1,)), jnp.ones(hw)
    ratio = np.asarray(learned.features(crop, sh, q, vis, t, t_max=10.0), np.float64)
    log = np.asarray(learned.features(crop, sh, q, vis, t, t_max=10.0, relative="log"), np.float64)
    n0 = len(learned.FEATURES)
    want = blurred / np.asarray(e, np.float64)[..., None, :]
    np.testing.assert_allclose(ratio[..., n0:], want.reshape(hw + (-1,)), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(log[..., n0:], np.log(1e-3 + want.reshape(hw + (-1,))) / 3.0,
                               rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(log[..., :n0], ratio[..., :n0])
    assert log[0, 0, n0:].max() == pytest.approx(np.log(1e-3) / 3.0, rel=1e-5)


def test_bad_options_are_refused_naming_the_field():
    with pytest.raises(ValueError, match="relative"):
        make_model("learned", relative="sqrt")
    with pytest.raises(ValueError, match="width"):
        make_model("learned", width=0)
    with pytest.raises(ValueError, match="edge"):
        make_model("learned", edge="wrap")
    with pytest.raises(ValueError, match="levels"):
        make_model("learned", levels=1)


def test_the_per_light_cache_renders_what_the_term_computes_itself_and_compiles_once():
    from difftrans.render.model import _light_cache_fn, visibility_key

    prior, model, inputs = _case()
    p = model.init(prior)
    p = {n: v._replace(w_out=v.w_out * 20.0) for n, v in p.items()}
    lights = model.with_light_cache(inputs.buffers, inputs.lights)
    term = model.terms[0]
    # the term's blurs, and the screen visibility its shadows read (Term.shadow_bias)
    assert set(lights.cached) == {term.cache_key, visibility_key(term.shadow_bias)}
    assert inputs.lights.cached is None
    assert lights.cached[term.cache_key].shape[:2] == (2, term.options["n_blur"])
    want = np.asarray(jax.jit(model.render_lights)(p, inputs.buffers, inputs.lights))
    got = np.asarray(jax.jit(model.render_lights)(p, inputs.buffers, lights))
    assert want.max() > 0
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7 * want.max())
    # the cache of new light values does not retrace; a model without caching terms is unchanged
    fn = _light_cache_fn((term,), model.shadow_biases)
    n = fn._cache_size()
    moved = dataclasses.replace(inputs.lights, light=inputs.lights.light._replace(
        intensity=inputs.lights.light.intensity * 2.0))
    model.with_light_cache(inputs.buffers, moved)
    assert fn._cache_size() == n == 1
    lam = make_model("lambert", prior, shadows=False)
    assert not lam.light_cached and lam.with_light_cache(inputs.buffers, inputs.lights) is inputs.lights
