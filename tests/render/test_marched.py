"""Marched single scattering (:mod:`difftrans.render.marched`) against closed forms.

The independent reference is a slab: a flat surface z = 0 over a medium down to z = −T, seen
from a direction α off the normal and lit from behind by a directional light travelling at φ off
the normal. Along the refracted ray (Snell, sin β = sin α / η) the light-side path length is
exactly (T − s cos β)/cos φ (a plane's depth map is linear in the texel coordinates, so bilinear
taps reproduce it), so the single-scattering integral has a closed form
∫₀^S exp(−σt (d_in(s) + s)) ds = e^{−σt T/cos φ} (1 − e^{−kS})/k, k = σt (1 − cos β / cos φ),
which the N-sample midpoint estimate must approach as O(1/N²). The Fresnel factors and the
Henyey–Greenstein phase are written out here from their textbook formulas. Also: Snell's law of
the refracted direction, the phase function's normalisation and mean cosine, jit == eager, the
vmapped light stack == a loop, gradients against central differences, and finite values and
gradients at degenerate inputs (grazing view, zero thickness, no light).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy import integrate

from difftrans.render.buffers import Buffers, LightInput, Screen, ViewThickness
from difftrans.render.marched import (
    MarchedIsotropic,
    MarchedParams,
    hg_phase,
    march_extent,
    refract_view,
)
from difftrans.render.registry import make_model
from tests.render import model_fixtures as F

T = 4.0  # slab thickness, mm
ETA = 1.4
ALPHA = math.radians(35.0)  # view angle off the normal
PHI = math.radians(50.0)  # the light's travel direction off the normal (from behind)
SIGMA_T = np.array([0.3, 0.8, 1.5])
ALBEDO = np.array([0.9, 0.7, 0.5])
G = 0.4
E = np.array([1.0, 0.8, 0.6])  # directional irradiance, W/mm²


def _fresnel(c, eta):
    """Unpolarised dielectric reflectance from outside at incidence cosine c (Fresnel equations)."""
    s = math.sqrt(1.0 - c * c) / eta
    ct = math.sqrt(1.0 - s * s)
    rs = (c - eta * ct) / (c + eta * ct)
    rp = (eta * c - ct) / (eta * c + ct)
    return 0.5 * (rs * rs + rp * rp)


def _hg(mu, g):
    return (1 - g * g) / (4 * math.pi * (1 + g * g - 2 * g * mu) ** 1.5)


def _slab(h=4, w=4, map_res=64, eta=ETA, alpha=ALPHA, phi=PHI, thickness=None):
    """(buffers, light input) of the slab: pixels on z = 0, |x|, |y| ≤ 2 mm."""
    gx = (np.arange(w) + 0.5) / w * 4.0 - 2.0
    gy = (np.arange(h) + 0.5) / h * 4.0 - 2.0
    xs, ys = np.meshgrid(gx, -gy, indexing="xy")
    pos = np.stack([xs, ys, np.zeros_like(xs)], -1)
    n = np.broadcast_to([0.0, 0.0, 1.0], pos.shape)
    v = np.broadcast_to([math.sin(alpha), 0.0, math.cos(alpha)], pos.shape)
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    one = np.ones(pos.shape[:2])
    scr = Screen(mask=f(one), position=f(pos), normal=f(n), geo_normal=f(n), uv=f(pos[..., :2] * 0),
                 view=f(v), distance=f(100 * one), depth=f(100 * one), focal=f(100.0))
    cos_b = math.sqrt(1 - (math.sin(alpha) / eta) ** 2)
    far = T / cos_b if thickness is None else thickness
    vt = ViewThickness(thickness=f(far * one), opaque_depth=f(1e4 * one), valid=f(one))
    buf = Buffers(screen=scr, view_thickness=vt, eta=eta)
    light = F.light_arrays("directional", direction=(math.sin(phi), 0.0, math.cos(phi)),
                           intensity=tuple(E))
    # an orthographic map around the slab's lit region, its near plane 30 mm before it
    fr = F.map_frame(light, center=np.array([-2.0, 0.0, -T / 2]), radius=9.0)
    fr["origin"] = np.array([-2.0, 0.0, -T / 2]) - 30.0 * fr["axis"]
    view = np.eye(4)
    view[:3, :3] = np.stack([fr["right"], fr["up"], fr["axis"]])
    view[:3, 3] = -view[:3, :3] @ fr["origin"]
    fr["view_proj"] = np.diag([1.0 / fr["half"], 1.0 / fr["half"], 1.0, 1.0]) @ view
    fr["far"] = 100.0
    c = (np.arange(map_res) + 0.5) / map_res * 2.0 - 1.0
    mx, my = np.meshgrid(c, -c, indexing="xy")
    o = fr["origin"] + fr["half"] * (mx[..., None] * fr["right"] + my[..., None] * fr["up"])
    t_hit = (-T - o[..., 2]) / fr["axis"][2]  # the ray from the near plane to the bottom z = −T
    assert np.all(t_hit > 0)
    normal = np.broadcast_to([0.0, 0.0, -1.0], o.shape)
    lm = F._light_map(fr, t_hit, normal)
    return buf, LightInput(light=light, depth_map=lm)


def _params(g=G):
    return MarchedParams(jnp.asarray(SIGMA_T, jnp.float32), jnp.asarray(ALBEDO, jnp.float32),
                         jnp.asarray([g], jnp.float32))


def _term(**opts):
    base = {"bias": 0.0, "mfp": 100.0, "s_max": 50.0}
    m = make_model("marched", **(base | opts))
    return m.terms[1]


def _render(term, params, buf, li):
    """The term's image (jitted: eager dispatch of the per-sample arithmetic is slow)."""
    from difftrans.render.model import shade_inputs

    f = jax.jit(lambda q, b, l: term.render(q, b, l, shade_inputs(b, l)))
    return np.asarray(f(params, buf, li), np.float64)


def _analytic(alpha=ALPHA, phi=PHI, eta=ETA, s_end=None, fresnel=True, refract=True):
    """The slab's single scattering in closed form (one pixel; every pixel is the same)."""
    sin_b = math.sin(alpha) / eta if refract else math.sin(alpha)
    cos_b = math.sqrt(1 - sin_b * sin_b)
    s1 = T / cos_b  # where the ray leaves the slab's bottom
    s_end = s1 if s_end is None else s_end
    mu = math.sin(phi) * sin_b + math.cos(phi) * cos_b  # wi · t
    k = SIGMA_T * (1.0 - cos_b / math.cos(phi))
    inside = min(s_end, s1)
    integral = np.exp(-SIGMA_T * T / math.cos(phi)) * -np.expm1(-k * inside) / k
    if s_end > s1:  # below the slab the depth map's path length is 0: exp(−σt s) only
        integral = integral + (np.exp(-SIGMA_T * s1) - np.exp(-SIGMA_T * s_end)) / SIGMA_T
    tr = (1 - _fresnel(math.cos(phi), eta)) * (1 - _fresnel(math.cos(alpha), eta)) if fresnel else 1.0
    return E * tr * ALBEDO * SIGMA_T * _hg(mu, G) * integral


# ---------------------------------------------------------------------------------------------
# the pieces
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("alpha_deg", [0.0, 30.0, 60.0, 89.0])
def test_refracted_direction_obeys_snell(alpha_deg):
    a = math.radians(alpha_deg)
    v = jnp.asarray([[math.sin(a), 0.0, math.cos(a)]], jnp.float32)
    n = jnp.asarray([[0.0, 0.0, 1.0]], jnp.float32)
    t = np.asarray(refract_view(v, n, ETA))[0]
    assert abs(np.linalg.norm(t) - 1.0) < 1e-6
    assert t[2] < 0 and abs(t[1]) < 1e-7
    np.testing.assert_allclose(-t[0], math.sin(a) / ETA, atol=1e-6)  # sin β = sin α / η
    np.testing.assert_allclose(np.asarray(refract_view(v, n, 1.0))[0], -np.asarray(v[0]), atol=1e-6)


@pytest.mark.parametrize("g", [-0.9, 0.0, 0.4, 0.9])
def test_hg_is_normalised_with_mean_cosine_g(g):
    p = lambda mu: float(hg_phase(jnp.asarray(mu, jnp.float64), g))  # noqa: E731
    with jax.enable_x64(True):
        total = 2 * math.pi * integrate.quad(p, -1, 1, points=[0.999], limit=200)[0]
        mean = 2 * math.pi * integrate.quad(lambda m: m * p(m), -1, 1, points=[0.999], limit=200)[0]
        one = p(0.3)
    assert abs(total - 1.0) < 1e-6 and abs(mean - g) < 1e-6
    assert abs(one - _hg(0.3, g)) < 1e-12


def test_march_extent():
    st = jnp.asarray([0.5, 2.0, 1.0])
    assert float(march_extent(st, 3.0, 100.0)) == pytest.approx(6.0)  # 3 / min σt
    assert float(march_extent(st, 3.0, 4.0)) == pytest.approx(4.0)
    np.testing.assert_allclose(np.asarray(march_extent(st, 3.0, 100.0, jnp.asarray([2.0, -1.0, 9.0]))),
                               [2.0, 0.0, 6.0])


# ---------------------------------------------------------------------------------------------
# the slab: closed form and convergence
# ---------------------------------------------------------------------------------------------


def test_slab_matches_the_closed_form_and_converges_as_one_over_n_squared():
    buf, li = _slab()
    ref = _analytic()
    with jax.enable_x64(True):
        b64, l64 = F.to_f64((buf, li))
        p64 = F.to_f64(_params())
        errs = {}
        for n in (2, 8, 32, 64):
            img = _render(_term(samples=n), p64, b64, l64)
            assert np.allclose(img, img[:1, :1], rtol=1e-9)  # every pixel is the same slab
            errs[n] = np.abs(img[0, 0] - ref) / ref
    assert errs[64].max() < 2e-4, errs
    # the midpoint rule's error falls as 1/N²: ×16 from 8 to 32 samples (per channel)
    ratio = errs[8] / errs[32]
    assert np.all((ratio > 12) & (ratio < 20)), ratio
    assert np.all(errs[2] > errs[8])


def test_slab_in_float32_at_the_default_sample_count():
    buf, li = _slab()
    img = _render(_term(), _params(), buf, li)
    np.testing.assert_allclose(img[0, 0], _analytic(), rtol=1e-2)  # 8 samples: ≈ 0.5 % off


def test_straight_light_behind_a_slab_is_exact_for_any_n():
    """Light straight behind, view along the normal: d_in + s = T for every s, so the integrand
    is constant and one sample is exact: L = E T_in T_out σs p(1) e^{−σt T} T."""
    buf, li = _slab(alpha=0.0, phi=0.0)
    ref = _analytic(alpha=0.0, phi=1e-4)  # k → 0: the integral tends to T e^{−σt T}
    ref0 = (E * (1 - _fresnel(1.0, ETA)) ** 2 * ALBEDO * SIGMA_T * (1 + G) / (4 * math.pi * (1 - G) ** 2)
            * np.exp(-SIGMA_T * T) * T)
    np.testing.assert_allclose(ref, ref0, rtol=1e-6)
    for n in (1, 3, 16):
        np.testing.assert_allclose(_render(_term(samples=n), _params(), buf, li)[0, 0], ref0, rtol=2e-5)


def test_unclipped_march_continues_below_the_slab_with_only_the_view_side_path():
    """Without ``clip`` the march runs mfp / min σt = 5 mm, past the slab's bottom at
    T / cos β ≈ 4.39 mm; there the depth map's path length is 0 (the closed form's second part)."""
    buf, li = _slab()
    with jax.enable_x64(True):
        b64, l64 = F.to_f64((buf, li))
        img = _render(_term(samples=64, clip=False, mfp=1.5), F.to_f64(_params()), b64, l64)
    np.testing.assert_allclose(img[0, 0], _analytic(s_end=1.5 / SIGMA_T.min()), rtol=2e-3)
    # clipped at a view thickness shorter than the slab's chord: the first part up to it
    buf2, li2 = _slab(thickness=2.0)
    img2 = _render(_term(samples=64), _params(), buf2, li2)
    np.testing.assert_allclose(img2[0, 0], _analytic(s_end=2.0), rtol=2e-4)


def test_options_fresnel_refract_isotropic_against_the_closed_form():
    buf, li = _slab()
    with jax.enable_x64(True):
        b64, l64 = F.to_f64((buf, li))
        p64 = F.to_f64(_params())
        # without Fresnel, marching straight on and clipped at the straight chord T / cos α
        b_straight, _ = _slab(thickness=T / math.cos(ALPHA))
        b_straight = F.to_f64(b_straight)
        img = _render(_term(samples=64, fresnel=False, refract=False), p64, b_straight, l64)
        np.testing.assert_allclose(img[0, 0], _analytic(fresnel=False, refract=False), rtol=2e-4)
        iso = make_model("marched", bias=0.0, mfp=100.0, s_max=50.0, samples=64,
                         phase="isotropic").terms[1]
        img_iso = _render(iso, F.to_f64(MarchedIsotropic(*_params()[:2])), b64, l64)
        hg = _render(_term(samples=64), p64, b64, l64)
    mu = math.sin(PHI) * math.sin(ALPHA) / ETA + math.cos(PHI) * math.sqrt(1 - (math.sin(ALPHA) / ETA) ** 2)
    np.testing.assert_allclose(img_iso[0, 0] / hg[0, 0], 1 / (4 * math.pi) / _hg(mu, G), rtol=1e-6)


def test_forward_scattering_brightens_the_back_lit_slab():
    buf, li = _slab()
    lo = _render(_term(), _params(-0.5), buf, li)[0, 0]
    hi = _render(_term(), _params(0.8), buf, li)[0, 0]
    assert np.all(hi > 3 * lo)


# ---------------------------------------------------------------------------------------------
# transformations and degenerate inputs
# ---------------------------------------------------------------------------------------------

H = W = 8


@pytest.fixture(scope="module")
def base():
    return F.random_case(31, h=H, w=W, kind="spot")


# jit == eager (marched, marched_small) and a stack of lights == a loop (marched):
# tests/render/test_model_grads.py's configuration lists


@pytest.mark.parametrize("config", ["marched", "marched_small"])
def test_gradients_match_central_differences(config):
    # the slab: smooth in every parameter (no texel or clamp boundary is crossed)
    buf, li = _slab()
    m = F.make(config)
    term = m.terms[-1]
    p = F.params_of(config, seed=3)[term.name]
    from difftrans.render.model import shade_inputs

    with jax.enable_x64(True):
        b64, l64, p64 = F.to_f64((buf, li, p))
        sh = shade_inputs(b64, l64)
        w = jnp.linspace(0.5, 1.5, 3)
        f = jax.jit(lambda q: jnp.sum(term.render(q, b64, l64, sh) * w))
        check_grads(f, (p64,), order=1, modes=["rev", "fwd"], eps=1e-6, atol=1e-6, rtol=1e-5)


def test_degenerate_inputs_are_finite_and_zero_where_no_light_can_scatter(base):
    buf, li = base
    m = F.make("marched")
    p = F.params_of("marched", seed=5)
    term = m.terms[1]
    s = buf.screen
    grazing = jnp.cross(s.normal, jnp.asarray([0.3, 0.2, 0.9]))
    grazing = grazing / jnp.maximum(jnp.linalg.norm(grazing, axis=-1, keepdims=True), 1e-12)
    cases = {
        "grazing": (dataclasses.replace(buf, screen=dataclasses.replace(
            s, view=grazing * s.mask[..., None])), li),
        "zero_thickness": (dataclasses.replace(buf, view_thickness=dataclasses.replace(
            buf.view_thickness, thickness=jnp.zeros_like(s.mask))), li),
        "no_light": (buf, dataclasses.replace(li, light=li.light._replace(
            intensity=jnp.zeros(3, jnp.float32)))),
        "eta_one": (dataclasses.replace(buf, eta=1.0), li),
    }
    from difftrans.render.model import shade_inputs

    for name, (b, li_) in cases.items():
        def f(q, b=b, li_=li_):
            img = term.render(q, b, li_, shade_inputs(b, li_))
            return jnp.sum(img), img

        (_, img), g = jax.jit(jax.value_and_grad(f, has_aux=True))(p[term.name])
        assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves((img, g))), name
        if name in ("zero_thickness", "no_light"):
            assert float(jnp.max(jnp.abs(img))) == 0.0, name
    # the model's off hook switches the term off exactly
    off = term.spec.off(term, F.PRIOR)
    assert float(jnp.max(jnp.abs(term.render(off, buf, li, shade_inputs(buf, li))))) == 0.0


def test_samples_beyond_the_options_range_are_refused():
    with pytest.raises(ValueError, match="samples: must be in 1..64"):
        make_model("marched", samples=0)
    with pytest.raises(ValueError, match="phase: use one of hg, isotropic"):
        make_model("marched", phase="rayleigh")
