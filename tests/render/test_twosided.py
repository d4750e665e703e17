"""Two-sided wrap (Unreal Substrate MSS_TwoSidedWrap, the legacy Two Sided Foliage): a NumPy
transcription of the documented behaviour — Substrate's energy-normalised wrap (n·l + w)/(1 + w)²
on the lit side (shadowed there only), the same wrap of −n·l on the back side times the
transmission colour and Unreal's D_GGX(a², saturate(−v·l)) lobe (a² = 0.36) or 1/π — on random
G-buffers; the lobe's normalisation; its limits (w = 0 and T = 0 is Lambert); jit/vmap; finite
values and gradients at degenerate inputs; recovery of known parameters; the Substrate slab export."""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from difftrans.render.registry import make_model
from difftrans.render.twosided import TWOSIDED, wrap_error
from tests.render import engine_trick_fixtures as E
from tests.render import model_fixtures as F


def np_twosided(p, buf, li, lobe: str, alpha: float, shadows: bool, bias: float = 0.1):
    s = F.np_screen(buf)
    pos, n, v = s["position"], s["normal"], s["view"]
    wi, e = F.np_incident(li.light, pos)
    nl = np.sum(n * wi, -1)[..., None]
    w = np.asarray(p.wrap, float)
    front = np.clip((nl + w) / (1.0 + w) ** 2, 0.0, 1.0)  # saturate((NoL + W) / Square(1 + W))
    back = np.clip((-nl + w) / (1.0 + w) ** 2, 0.0, 1.0)
    vis = np.where(nl > 0, F.np_pcf(li.shadow_map, pos, bias, normal=n)[..., None], 1.0) if shadows else 1.0
    if lobe == "ggx":
        c = np.clip(-np.sum(v * wi, -1), 0.0, 1.0)[..., None]  # saturate(-VoL)
        a2 = alpha**2
        d = (c * a2 - c) * c + 1.0
        scatter = a2 / (np.pi * d * d)
    else:
        scatter = 1.0 / np.pi
    out = np.asarray(p.albedo, float) / np.pi * front * vis + np.asarray(p.transmission, float) * back * scatter
    return s["mask"][..., None] * out * e


@pytest.mark.parametrize("lobe,shadows", [("ggx", True), ("lambert", False)])
@pytest.mark.parametrize("kind", ["point", "directional"])
def test_matches_numpy_transcription(lobe, shadows, kind):
    buf, li = F.random_case(41, h=8, w=8, kind=kind)
    m = make_model("twosided", F.PRIOR, lobe=lobe, shadows=shadows)
    p = m.random_init(jax.random.key(5), F.PRIOR, 0.6)
    got = np.asarray(jax.jit(m)(p, buf, li), np.float64)
    want = np_twosided(p["twosided"], buf, li, lobe, 0.6, shadows)
    assert want.max() > 0
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=1e-6 * want.max())


def test_ggx_lobe_is_a_normalised_distribution():
    """Unreal's D_GGX is Walter et al.'s GGX: ∫ D(c)·c dω over the hemisphere is 1 (any α)."""
    from difftrans.render.twosided import ggx_lobe

    for alpha in (0.6, 0.3, 1.0):
        val, _ = integrate.quad(lambda c, a=alpha: 2 * np.pi * c * float(ggx_lobe(np.float64(c), a)), 0, 1,
                                limit=200)
        assert abs(val - 1.0) < 1e-6, alpha


def test_limits_lambert_and_back_light():
    """w = 0, T = 0: Lambert exactly; light straight from behind a sample seen head-on (n·l = −1,
    v·−l = 1): front 0, back = 1/(1 + w), lobe peak 1/(π a²)."""
    buf, li = F.random_case(42, h=8, w=8, kind="point")
    m = make_model("twosided", F.PRIOR)
    p = E.with_fields(m.init(F.PRIOR), "twosided", wrap=[0.0] * 3, transmission=[0.0] * 3)
    lam = make_model("lambert", F.PRIOR)
    a = np.asarray(m(p, buf, li))
    b = np.asarray(lam({"lambert": lam.init(F.PRIOR)["lambert"]._replace(albedo=p["twosided"].albedo)},
                       buf, li))
    assert b.max() > 0
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9 * b.max())

    sbuf = E.sphere_buffers(13, 13)
    behind = E.sphere_light(E.directional((0.0, 0.0, 1.0), (1.0, 1.0, 1.0)))
    q = E.with_fields(p, "twosided", wrap=[0.2, 0.5, 0.9], transmission=[0.7, 0.5, 0.3])
    img = np.asarray(make_model("twosided", F.PRIOR, shadows=False)(q, sbuf, behind))
    c = 6  # the centre sample: n = v = +z, the light travels +z
    want = np.array([0.7, 0.5, 0.3]) / (1 + np.array([0.2, 0.5, 0.9])) / (np.pi * 0.36)
    np.testing.assert_allclose(img[c, c], want, rtol=2e-3)


def test_degenerate_inputs_are_finite():
    """Wrap 0 and 1, back light (n·l = −1), the lobe's peak (v·−l = 1), grazing light, an empty
    mask: finite images and gradients; the empty mask draws nothing."""
    buf, li = F.random_case(44, h=8, w=8, kind="directional")
    p = F.params_of("twosided", seed=4)
    fn = F.compiled("twosided")
    s = buf.screen
    k = int(np.argmax(np.asarray(s.mask).reshape(-1)))
    cases = [(E.with_fields(p, "twosided", wrap=[w] * 3), buf, li) for w in (0.0, 1.0)]
    back_n = jnp.broadcast_to(li.light.direction, s.normal.shape) * s.mask[..., None]
    cases.append((p, replace(buf, screen=replace(s, normal=back_n)), li))
    cases.append((p, buf, replace(li, light=li.light._replace(direction=-s.view.reshape(-1, 3)[k]))))
    graze = jnp.cross(s.normal, jnp.broadcast_to(li.light.direction, s.normal.shape))
    cases.append((p, replace(buf, screen=replace(s, normal=graze / (jnp.linalg.norm(
        graze, axis=-1, keepdims=True) + 1e-12))), li))
    empty = replace(s, mask=jnp.zeros_like(s.mask), position=s.position * 0, normal=s.normal * 0,
                    uv=s.uv * 0, view=s.view * 0)
    cases.append((p, replace(buf, screen=empty), li))
    for q, b, lt in cases:
        (_, img), g = fn(q, b, lt)
        assert np.all(np.isfinite(np.asarray(img)))
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(g))
    (_, img), g = fn(*cases[-1])
    assert float(jnp.max(jnp.abs(img))) == 0.0


def test_recovers_known_parameters():
    m = make_model("twosided", F.PRIOR, shadows=False)
    buf = E.sphere_buffers(12, 12)
    dirs = [(0.3, -0.2, -1.0), (1.0, 0.0, -0.2), (-1.0, 0.3, 0.1), (0.2, 0.9, 0.4), (0.25, -0.1, 1.0),
            (-0.5, 0.0, 0.8)]
    lights = F.stack([E.sphere_light(E.directional(d)) for d in dirs])
    p0 = m.init(F.PRIOR)
    truth = E.with_fields(p0, "twosided", albedo=[0.6, 0.35, 0.2], wrap=[0.5, 0.3, 0.15],
                          transmission=[0.4, 0.25, 0.1])
    got, c, c0 = E.recover(m, truth, p0, buf, lights, steps=60)
    assert c < 1e-8 * c0
    E.assert_recovered(got, truth, "twosided", rtol=1e-2)


def test_engine_maps_the_substrate_slab():
    t = make_model("twosided", F.PRIOR).terms[0]
    p = t.init(F.PRIOR)._replace(wrap=jnp.full(3, 0.5))
    eng, missing = TWOSIDED.engine(t, p)
    slab = eng["twosided"]["unreal_substrate_slab"]
    assert slab["SubSurfaceType"] == {"value": "MSS_TwoSidedWrap", "exact": True}
    assert slab["wrap"]["exact"] and slab["SubsurfaceColor"]["exact"] and missing == []
    np.testing.assert_allclose(slab["SubsurfaceColor"]["value"], np.asarray(p.transmission), rtol=1e-6)
    block = eng["engines"]["unreal_substrate_slab"]["fields"]  # engine.json's Substrate slab block
    assert block["SubSurfaceType"] == {"value": "MSS_TwoSidedWrap", "exact": True}
    assert block["DiffuseAlbedo"]["exact"] and not block["SSSMFP"]["exact"]
    np.testing.assert_allclose(block["DiffuseAlbedo"]["value"], np.asarray(p.albedo), rtol=1e-6)
    # another wrap: the error is the largest gap between the two wrap functions (brute force here)
    w = np.array([0.0, 0.2, 1.0])
    eng, missing = TWOSIDED.engine(t, p._replace(wrap=jnp.asarray(w, jnp.float32)))
    x = np.linspace(-1, 1, 100001)[:, None]
    f = np.maximum(x + w, 0) / (1 + w) ** 2
    g = np.maximum(x + 0.5, 0) / 2.25
    want = np.abs(f - g).max(0) / f.max(0)
    np.testing.assert_allclose(eng["twosided"]["unreal_substrate_slab"]["wrap"]["max_rel_error"], want,
                               rtol=1e-3)
    np.testing.assert_allclose(wrap_error(w), want, rtol=1e-3)
    assert not eng["twosided"]["unreal_substrate_slab"]["wrap"]["exact"] and any("0.5" in m for m in missing)
    albedo = eng["engines"]["unreal_substrate_slab"]["fields"]["DiffuseAlbedo"]
    assert not albedo["exact"]
    np.testing.assert_allclose(albedo["error"]["value"], want, rtol=1e-3)
    lt = make_model("twosided", F.PRIOR, lobe="lambert").terms[0]
    _, missing = TWOSIDED.engine(lt, p)
    assert any("lobe" in m for m in missing)
