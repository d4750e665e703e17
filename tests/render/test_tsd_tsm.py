"""TSD with translucent shadow maps (d'Eon & Luebke, GPU Gems 3 ch. 14): with zero transmission it
is ``tsd`` exactly; the carried light is a NumPy transcription of the chapter's step (the
depth-map thickness d and the entry uv read from the map, each Gaussian component's blurred light
map at the entry uv attenuated by exp(−(k d)²/2σ²), k = σ_max/ℓ, and faded in over 6σ of the
distance d from entry to exit); light
that enters at the back reaches the front only through the map (blocking the entry side or
pointing the map at an unlit entry point removes it — both fail for the ``combined`` model's
independent sum); jit/vmap; degenerate inputs; recovery of known parameters; the engine mapping
(the kernel's HDRP/Unreal profile and the fitted transmission)."""

from __future__ import annotations

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from difftrans.render.registry import make_model
from difftrans.render.tsd import GaussTSD, blur_texture, prepare_blur, texel_irradiance
from tests.render import engine_trick_fixtures as E
from tests.render import model_fixtures as F

GAUSSIANS = {"kernel": "gaussians", "n_gauss": 2, "edge": "normalize", "stretch": False, "mix": False,
             "shadows": False}
OPTS = {"tsd_tsm": {}, "tsd_tsm_gaussians": GAUSSIANS}


def _tsd_params(p):
    """The ``tsd`` term's parameters inside a ``tsd_tsm`` parameter set."""
    from difftrans.render.tsd import GaussiansTSD

    if hasattr(p, "sigma"):
        return GaussTSD(p.albedo, p.sigma, p.mix)
    return GaussiansTSD(p.albedo, p.variances, p.weights, p.mix)


@pytest.mark.parametrize("config", list(OPTS))
def test_zero_transmission_is_tsd_exactly(config):
    buf, li = F.random_case(51, h=8, w=8, kind="spot")
    m = F.make(config)
    p = F.params_of(config, seed=1)["tsd_tsm"]
    tsd = make_model("tsd", F.PRIOR, **OPTS[config])
    b2, l2 = F.strip_passes(m, buf, li)
    got = np.asarray(m({"tsd_tsm": p._replace(transmission=jnp.zeros(3))}, b2, l2))
    want = np.asarray(tsd({"tsd": _tsd_params(p)}, *F.strip_passes(tsd, buf, li)))
    assert want.max() > 0
    np.testing.assert_array_equal(got, want)
    assert not np.array_equal(np.asarray(m({"tsd_tsm": p}, b2, l2)), want)  # and T is not 0 here


def np_transmission(p, buf, li, maps, sigmas, weights, trans_bias=0.1):
    """T of the module docstring from the component light maps, in NumPy (float64)."""
    s = F.np_screen(buf)
    lm = li.depth_map
    d = F.np_depth_thickness(lm, s["position"], trans_bias)[..., None]
    xy = F.np_project(lm, s["position"])
    ua = F.np_nearest(lm.uv, xy, "border", 0.0)
    hit = (F.np_nearest(lm.depth, xy, "border", float(lm.far)) < float(lm.far))[..., None]
    n = buf.uv.mask.shape[0]
    k = np.max(sigmas, axis=0) / np.asarray(p.falloff, float)  # the chapter's depth scale
    txy = np.stack([ua[..., 0] * n - 0.5, ua[..., 1] * n - 0.5], -1)
    total = 0.0
    for b, sig, w in zip(maps, sigmas, weights, strict=True):
        fade = np.exp(-((k * d) ** 2) / (2 * sig**2))
        gate = np.clip(d / (6 * sig), 0, 1)  # A lies on the light's ray through C, d away
        total = total + w * fade * gate * F.np_bilinear(np.asarray(b, float), txy, "clamp")
    return np.asarray(p.transmission, float) * hit * total


@pytest.mark.parametrize("config", list(OPTS))
@pytest.mark.parametrize("kind", ["point", "directional"])
def test_carried_light_matches_the_chapters_step(config, kind):
    """Model − tsd (same kernel) = mask·albedo/π·T with T computed in NumPy from the component
    light maps made by tsd's own blur (one Gaussian each)."""
    buf, li = F.random_case(52, h=8, w=8, kind=kind)
    o = make_model("tsd", F.PRIOR, **OPTS[config]).terms[0].options
    p = F.params_of(config, seed=2, scale=0.5)["tsd_tsm"]
    p = p._replace(falloff=p.falloff * 4.0)  # the random maps' thicknesses reach ~30 mm
    if hasattr(p, "sigma"):
        sigmas, weights = [np.asarray(p.sigma, float)], [np.ones(3)]
    else:
        sigmas = [np.full(3, np.sqrt(float(v))) for v in np.asarray(p.variances)]
        weights = list(np.asarray(p.weights, float))
    irr = texel_irradiance(buf.uv, li, o["shadows"], o["bias"])
    maps = [blur_texture(irr, buf.uv, prepare_blur(GaussTSD(p.albedo, jnp.asarray(sg, jnp.float32), p.mix),
                                                   "gauss", buf.uv, stretch=o["stretch"], edge=o["edge"],
                                                   levels=o["levels"]), o["edge"]) for sg in sigmas]
    tsd = make_model("tsd", F.PRIOR, **OPTS[config])
    base = np.asarray(tsd({"tsd": _tsd_params(p)}, *F.strip_passes(tsd, buf, li)), np.float64)
    got = np.asarray(F.render(config, {"tsd_tsm": p}, buf, li), np.float64)
    trans = np_transmission(p, buf, li, maps, sigmas, weights)
    want = base + np.asarray(buf.screen.mask)[..., None] * np.asarray(p.albedo) / np.pi * trans
    carried = got - base
    assert np.abs(carried).max() > 0.05 * np.abs(got).max()  # the carried light is a real share
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=2e-6 * np.abs(want).max())


def _back_lit_sphere():
    """The analytic sphere (camera on +z) with its lat-long atlas, lit from behind (a directional
    light travelling +z); the front region n_z > 0.5 gets no direct light."""
    buf = E.sphere_buffers(12, 12, n_uv=32)
    li = E.sphere_light(E.directional((0.0, 0.0, 1.0), (1.0, 1.0, 1.0)), map_res=64)
    front = (np.asarray(buf.screen.normal)[..., 2] > 0.5) & (np.asarray(buf.screen.mask) > 0)
    return buf, li, front


def _through_map_only(model, params, buf, li, front) -> dict:
    """The front's light, and with the entry side blocked (a shadow map occluding everything) or
    the map's entry uv pointed at an unlit point (the front's centre)."""
    blocked = replace(li, shadow_map=replace(li.shadow_map, depth=jnp.zeros_like(li.shadow_map.depth)))
    unlit = jnp.broadcast_to(jnp.asarray([0.5, 0.5], jnp.float32), li.depth_map.uv.shape)
    moved = replace(li, depth_map=replace(li.depth_map, uv=unlit))
    f = jax.jit(model)
    return {k: float(np.asarray(f(params, buf, lt))[front].max())
            for k, lt in (("lit", li), ("blocked", blocked), ("moved", moved))}


def test_light_entering_at_the_back_reaches_the_front_only_through_the_map():
    buf, li, front = _back_lit_sphere()
    tsm = make_model("tsd_tsm", F.PRIOR, stretch=False, mix=False)
    p = E.with_fields(tsm.init(F.PRIOR), "tsd_tsm", sigma=[1.2, 1.0, 0.8], falloff=[30.0, 25.0, 20.0],
                      transmission=[0.8, 0.8, 0.8])
    got = _through_map_only(tsm, p, buf, li, front)
    assert got["lit"] > 0.01
    # (what is left: the few atlas texels whose shadow lookups fall off the map, and the kernel's
    # tail 8 texels from the terminator)
    assert got["blocked"] < 1e-3 * got["lit"] and got["moved"] < 1e-3 * got["lit"], got

    # the combined model's transmission ignores where the light entered: the same test fails
    comb = make_model("combined", F.PRIOR, stretch=False, mix=False)
    q = comb.init(F.PRIOR)
    q = {"tsd": q["tsd"]._replace(sigma=p["tsd_tsm"].sigma, albedo=p["tsd_tsm"].albedo),
         "transmission": q["transmission"]}
    other = _through_map_only(comb, q, buf, li, front)
    assert other["lit"] > 0
    assert other["blocked"] > 0.5 * other["lit"] and other["moved"] == other["lit"], other


@pytest.mark.parametrize("config", list(OPTS))
def test_degenerate_inputs_are_finite(config):
    """Zero thickness where the map saw a surface (depth just short of far: gate 0), a map that
    saw nothing, every entry uv 0, zero widths with thickness, zero transmission, an empty mask: finite images and gradients; the empty mask draws nothing."""
    buf, li = F.random_case(54, h=8, w=8, kind="point")
    p = F.params_of(config, seed=4)
    fn = F.compiled(config)
    lm = li.depth_map
    width = {"sigma": [0.0] * 3} if config == "tsd_tsm" else {"variances": [1e-6, 1e-6]}
    cases = [(p, buf, replace(li, depth_map=replace(lm, depth=jnp.full_like(lm.depth, lm.far - 1e-3)))),
             (p, buf, replace(li, depth_map=replace(lm, depth=jnp.full_like(lm.depth, lm.far)))),
             (p, buf, replace(li, depth_map=replace(lm, uv=jnp.zeros_like(lm.uv)))),
             (E.with_fields(p, "tsd_tsm", **width), buf, li),
             (E.with_fields(p, "tsd_tsm", transmission=[0.0] * 3), buf, li)]
    s = buf.screen
    cases.append((p, replace(buf, screen=replace(s, mask=jnp.zeros_like(s.mask), position=s.position * 0,
                                                 normal=s.normal * 0, uv=s.uv * 0, view=s.view * 0)), li))
    for q, b, lt in cases:
        (_, img), g = fn(q, b, lt)
        assert np.all(np.isfinite(np.asarray(img)))
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(g))
    (_, img), g = fn(*cases[-1])
    assert float(jnp.max(jnp.abs(img))) == 0.0


def test_recovers_known_parameters():
    """The back-lit sphere with side and front lights: the kernel, albedo, mix, transmission and
    falloff come back from the prior's guess."""
    m = make_model("tsd_tsm", F.PRIOR, stretch=False)
    buf = E.sphere_buffers(12, 12, n_uv=16)
    dirs = [(0.0, 0.0, 1.0), (0.6, 0.2, 0.8), (1.0, 0.0, -0.3), (-0.3, 0.2, -1.0)]
    lights = F.stack([E.sphere_light(E.directional(d), map_res=32) for d in dirs])
    p0 = m.init(F.PRIOR)
    truth = E.with_fields(p0, "tsd_tsm", albedo=[0.6, 0.4, 0.3], sigma=[1.6, 1.0, 0.6],
                          mix=[0.2, 0.3, 0.4], transmission=[0.7, 0.5, 0.3], falloff=[12.0, 6.0, 3.0])
    got, c, c0 = E.recover(m, truth, p0, buf, lights, steps=60)
    assert c < 1e-7 * c0
    E.assert_recovered(got, truth, "tsd_tsm", rtol=2e-2)


def test_engine_maps_the_kernels_profile_and_the_transmission():
    from difftrans.render.profiles import kernel_profile
    from difftrans.render.tsd_tsm import TSD_TSM, transmission_curve

    t = make_model("tsd_tsm", F.PRIOR).terms[0]
    p = t.init(F.PRIOR)
    eng, missing = TSD_TSM.engine(t, p)
    assert eng["subsurface_profile"] == kernel_profile("gauss", p, True)
    assert eng["tsd_blur"]["components"] == 1 and eng["tsd_blur"]["exact"]
    tr = eng["tsm_transmission"]
    ts = np.linspace(*tr["thickness_mm"], 64)
    curve = transmission_curve(p, "gauss", ts)
    # one Gaussian: k = sigma / l, so tau exp(-(k t)^2 / 2 sigma^2) = tau exp(-t^2 / 2 l^2)
    want = np.asarray(p.transmission) * np.exp(-(ts[:, None] / np.asarray(p.falloff)) ** 2 / 2)
    np.testing.assert_allclose(curve, want, rtol=1e-5)
    d = np.asarray(eng["subsurface_profile"]["burley_d_mm"])
    h = 0.25 * (np.exp(-ts[:, None] / d) + 3 * np.exp(-ts[:, None] / (3 * d)))
    tint = np.asarray(tr["unity_hdrp"]["transmission_tint"])
    err = np.sqrt(((tint * h - curve) ** 2).mean(0)) / curve.max(0)
    assert abs(err.max() - tr["unity_hdrp"]["max_rel_rms_error"]) < 1e-6
    assert tr["unreal"]["max_rel_rms_error"] <= tr["unity_hdrp"]["max_rel_rms_error"] + 1e-9
    assert any("tsd_tsm" in x for x in missing) and not tr["exact"]
