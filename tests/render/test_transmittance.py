"""The shadow-map transmittance terms against NumPy implementations written from their sources:
Jimenez et al. 2010 (``SSSSTransmittance``: t = |shadow-map depth − depth| at the shrunk point,
d = 8.25(1 − translucency)/sssWidth·t, six Gaussians exp(−d²/v) with d'Eon's skin table,
× saturate(0.3 + N·(−L))) and Unity HDRP (T = (A/4)(e^(−t/d) + 3e^(−t/3d)) of the remapped baked
thickness, thick mode attenuated by e^(−(t_shadow − t_baked)⁺/3d), × the 15° wrapped back light);
their limits and degenerate inputs; thin against thick; recovery of known parameters."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from difftrans.render.registry import make_model
from tests.render import model_fixtures as F
from tests.render import transmittance_fixtures as T
from tests.render.test_model_reference import KINDS, assert_close, case, np_front, shading

# d'Eon & Luebke's skin sum of Gaussians as the reference code lists it: variance (mm²), R, G, B
SKIN = np.array([[0.0064, 0.233, 0.455, 0.649], [0.0484, 0.1, 0.336, 0.344],
                 [0.187, 0.118, 0.198, 0.0], [0.567, 0.113, 0.007, 0.007],
                 [1.99, 0.358, 0.004, 0.0], [7.41, 0.078, 0.0, 0.0]])
HDRP_WRAP = np.sin(np.radians(15.0))  # cos(90° − 15°)


def front_of(model, buf, li, p):
    """The model's front-lit diffuse term in NumPy (Lambert or wrap, its own shadow option)."""
    front = model.terms[0]
    variant = "lambert" if front.kind == "lambert" else front.options["variant"]
    o = front.options
    return np_front(buf, li, p[front.name], variant, o["shadows"], o["bias"])


def np_depth_lookup(lm, q, filtering):
    look = F.np_bilinear if filtering == "bilinear" else F.np_nearest
    return look(np.asarray(lm.depth, float), F.np_project(lm, q), "border", float(lm.far))


def np_jimenez(buf, li, p, o):
    s, wi, e, nl = shading(buf, li)
    q = s["position"] - o["shrink"] * s["normal"]
    z = np_depth_lookup(li.depth_map, q, o["filtering"])
    t = np.abs(F.np_light_distance(li.depth_map, q) - z)
    d = 8.25 * (1.0 - float(np.asarray(p.translucency)[0])) / o["width"] * t
    if o["profile"] == "skin":
        w = SKIN[:, 1:] * np.asarray(p.tint)[None]
    else:
        w = np.asarray(p.weights, float)
    prof = sum(w[i] * np.exp(-(d[..., None] ** 2) / SKIN[i, 0]) for i in range(6))
    back = np.clip(o["boost"] - nl, 0.0, 1.0)
    return s["mask"][..., None] * prof * back * e / np.pi


def np_hdrp(buf, li, p, o):
    s, wi, e, nl = shading(buf, li)
    a, dd, (rmin, rmax) = (np.asarray(x, float) for x in (p.tint, p.d, p.remap))
    tb = rmin + (rmax - rmin) * (1.0 - np.asarray(buf.screen.local_thickness, float))
    trans = 0.25 * a * (np.exp(-tb[..., None] / dd) + 3.0 * np.exp(-tb[..., None] / (3.0 * dd)))
    if o["mode"] == "thick":
        q = s["position"] - o["shrink"] * s["normal"]
        ts = np.maximum(F.np_light_distance(li.depth_map, q)
                        - np_depth_lookup(li.depth_map, q, o["filtering"]), 0.0)
        trans = trans * np.exp(-np.maximum(ts - tb, 0.0)[..., None] / (3.0 * dd))
    back = np.clip((HDRP_WRAP - nl) / (1.0 + HDRP_WRAP) ** 2, 0.0, 1.0)
    return s["mask"][..., None] * trans * back * e / np.pi


JIMENEZ = ("transmittance", "transmittance_fitted_nearest")
HDRP = ("transmittance_hdrp_thick", "transmittance_hdrp_thin")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("config", JIMENEZ + HDRP)
def test_matches_numpy_reference(config, kind):
    buf, li = case(61, kind)
    m = F.make(config)
    p = F.params_of(config, seed=8)
    back = m.terms[1]
    ref = front_of(m, buf, li, p) + (np_jimenez if back.kind == "transmittance" else np_hdrp)(
        buf, li, p[back.name], back.options)
    img = F.render(config, p, buf, li)
    assert float(np.abs(ref).max()) > 0
    assert_close(img, ref, rtol=5e-4, atol_rel=2e-5)


def _back_only(config, buf, li, p):
    """The transmitted part: the model's image minus its front term's (JAX, same compiled fn)."""
    m = F.make(config)
    front = m.terms[0].name
    q = dict(p)
    q[front] = q[front]._replace(albedo=jnp.zeros_like(q[front].albedo))
    return np.asarray(F.render(config, q, buf, li), float)


def test_jimenez_translucency_one_is_zero_thickness_and_boost_is_the_grazing_value():
    """translucency → 1 (d = 0): P = Σ w = the tint, at any thickness; with n·l = 0 (grazing)
    saturate(0.3 − n·l) = 0.3, and light exactly behind (n·l = −1) gives 1."""
    config = "transmittance"
    buf, li = case(62, "point")
    p = F.params_of(config, seed=9)
    tint = np.array([0.7, 0.4, 0.2])
    p = T.with_fields(p, "transmittance", translucency=[1.0], tint=tint)
    s, wi, e, nl = shading(buf, li)
    for cos, factor in ((0.0, 0.3), (-1.0, 1.0)):
        # a normal at the wanted angle to the light direction
        side = F.unit(np.cross(wi, np.random.default_rng(0).normal(size=wi.shape)))
        n = cos * wi + np.sqrt(1 - cos ** 2) * side
        n = jnp.asarray(n * s["mask"][..., None], jnp.float32)
        scr = dataclasses.replace(buf.screen, normal=n)
        got = _back_only(config, dataclasses.replace(buf, screen=scr), li, p)
        want = s["mask"][..., None] * tint * factor * e / np.pi
        assert_close(got, want, rtol=1e-4)


def test_jimenez_thickness_on_the_sphere_is_the_chord():
    """On the analytic sphere the depth-map thickness at a back-lit point is the chord from the
    light's entry point (ray–sphere intersection), up to the map's bilinear error."""
    from difftrans.render.transmittance import jimenez_thickness

    buf, _ = F.sphere_case(16, 16)
    lights = T.sphere_lights(((10.0, -5.0, -55.0),), res=64)
    li = F.light_index(lights, 0)
    s = F.np_screen(buf)
    lookup = jax.jit(lambda lm, p, n: jimenez_thickness(lm, p, n, 0.0))
    t = np.asarray(lookup(li.depth_map, buf.screen.position, buf.screen.normal))
    lp = np.asarray(li.light.position, float)
    d = F.unit(s["position"] - lp)
    b = np.sum((lp - 0.0) * d, -1)
    disc = b * b - (lp @ lp - 100.0)
    entry = -b - np.sqrt(np.maximum(disc, 0.0))
    chord = np.linalg.norm(s["position"] - lp, axis=-1) - entry
    # points well inside the light's silhouette, where bilinear depth is smooth
    inner = (s["mask"] > 0) & (chord > 3.0) & (disc > 40.0)
    assert inner.sum() > 20
    np.testing.assert_allclose(t[inner], chord[inner], atol=0.35)


def test_hdrp_thin_ignores_the_shadow_map_and_thick_equals_thin_below_the_baked_thickness():
    buf, li = case(63, "point")
    thin, thick = "transmittance_hdrp_thin", "transmittance_hdrp_thick"
    p = F.params_of(thick, seed=10)  # the same parameter layout in both modes
    p = T.with_fields(p, "hdrp_transmission", remap=[1.0, 6.0], d=[3.0, 1.5, 0.8])
    lm = li.depth_map
    far = dataclasses.replace(lm, depth=jnp.full_like(lm.depth, lm.far))
    li_zero = dataclasses.replace(li, depth_map=dataclasses.replace(
        li.depth_map, depth=jnp.zeros_like(li.depth_map.depth)))
    a = _back_only(thin, buf, li, p)
    b = _back_only(thin, buf, li_zero, p)
    np.testing.assert_array_equal(a, b)  # thin: the depth map is not read
    assert float(np.abs(a).max()) > 0
    # thick with a map that measures zero thickness everywhere (depth = far: dist − far < 0):
    # t_s = 0 <= t_b, so thick = thin exactly
    c = _back_only(thick, buf, dataclasses.replace(li, depth_map=far), p)
    assert_close(c, a, rtol=1e-5)
    # with a map that measures more than the baked thickness, thick is darker, never brighter
    d = _back_only(thick, buf, li_zero, p)
    assert np.all(d <= a + 1e-7) and float((a - d).max()) > 1e-3 * float(a.max())


def test_hdrp_zero_thickness_transmits_the_tint():
    """Remap (0, 0): t = 0, T = (A/4)(1 + 3) = A; at n·l = −1 the wrap gives (1 + w)/(1 + w)²."""
    config = "transmittance_hdrp_thin"
    buf, li = case(64, "point")
    p = F.params_of(config, seed=11)
    a = np.array([0.6, 0.3, 0.1])
    p = T.with_fields(p, "hdrp_transmission", tint=a, remap=[0.0, 0.0])
    s, wi, e, nl = shading(buf, li)
    facing_away = jnp.asarray(-wi * s["mask"][..., None], jnp.float32)
    scr = dataclasses.replace(buf.screen, normal=facing_away)
    got = _back_only(config, dataclasses.replace(buf, screen=scr), li, p)
    want = s["mask"][..., None] * a / (1.0 + HDRP_WRAP) * e / np.pi
    assert_close(got, want, rtol=1e-4)


def test_hdrp_and_jimenez_options_are_validated():
    with pytest.raises(ValueError, match="mode: applies only when form = 'hdrp'"):
        make_model("transmittance", mode="thin")
    with pytest.raises(ValueError, match="profile: applies only when form = 'jimenez'"):
        make_model("transmittance", form="hdrp", profile="fitted")
    with pytest.raises(ValueError, match="mode"):
        make_model("transmittance", form="hdrp", mode="thinnest")
    with pytest.raises(ValueError, match="width"):
        make_model("transmittance", width=0.0)


def test_degenerate_inputs_give_finite_values_and_gradients():
    """Zero thickness, a map that saw nothing, a light inside the surface, zero-length normals;
    every kind and mode (the shared gradient suite covers these generically; here on values)."""
    buf, li = case(65, "spot")
    s = buf.screen
    cases = {
        "zero_thickness": (buf, dataclasses.replace(li, depth_map=dataclasses.replace(
            li.depth_map, depth=jnp.full_like(li.depth_map.depth, 0.0)))),
        "light_on_surface": (buf, dataclasses.replace(li, light=li.light._replace(
            position=s.position.reshape(-1, 3)[int(np.argmax(np.asarray(s.mask).reshape(-1)))]))),
        "zero_normals": (dataclasses.replace(buf, screen=dataclasses.replace(
            s, normal=jnp.zeros_like(s.normal))), li),
        "zero_local_thickness": (dataclasses.replace(buf, screen=dataclasses.replace(
            s, local_thickness=jnp.zeros_like(s.mask))), li),
    }
    for config in JIMENEZ + HDRP:
        p = F.params_of(config, seed=12)
        for name, (b, lt) in cases.items():
            (_, img), g = F.compiled(config)(p, b, lt)
            assert np.all(np.isfinite(np.asarray(img))), (config, name)
            leaves = jax.tree.leaves(g)
            assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves), (config, name)


# ---------------------------------------------------------------------------------------------
# recovery from synthetic targets (the analytic sphere, lit from six sides)
# ---------------------------------------------------------------------------------------------


def _sphere(varying: bool = False):
    buf = T.sphere_buffers(12, 12)
    if varying:
        buf = T.sphere_buffers(12, 12, local_thickness=T.varying_local_thickness(buf))
    return buf, T.sphere_lights(T.RING[:5])


def test_jimenez_recovers_translucency_tint_and_albedo():
    buf, lights = _sphere()
    model = make_model("transmittance", F.PRIOR)
    p0 = model.init(F.PRIOR)
    truth = T.with_fields(p0, "transmittance", translucency=[0.7], tint=[0.5, 0.3, 0.15])
    truth = T.with_fields(truth, "lambert", albedo=[0.55, 0.35, 0.25])
    got, loss = T.recover(model, truth, p0, buf, lights)
    assert loss < 1e-8
    np.testing.assert_allclose(got["transmittance"].translucency, [0.7], atol=1e-3)
    np.testing.assert_allclose(got["transmittance"].tint, [0.5, 0.3, 0.15], rtol=1e-3)
    np.testing.assert_allclose(got["lambert"].albedo, [0.55, 0.35, 0.25], rtol=1e-3)


HDRP_TRUTH = {"tint": [0.6, 0.35, 0.2], "d": [4.0, 2.0, 1.0], "remap": [0.5, 3.0]}
HDRP_START = {"tint": [0.4, 0.25, 0.3], "d": [2.5, 3.0, 0.6], "remap": [1.0, 5.0]}


def test_hdrp_thick_recovers_tint_scattering_distance_and_remap():
    """Thick mode: the shadow map's thickness in mm fixes the length scale, so every parameter
    is identifiable (from a start away from the truth in every field)."""
    buf, lights = _sphere(varying=True)
    model = make_model("transmittance", F.PRIOR, form="hdrp")
    p = model.init(F.PRIOR)
    truth = T.with_fields(p, "hdrp_transmission", **HDRP_TRUTH)
    start = T.with_fields(p, "hdrp_transmission", **HDRP_START)
    got, loss = T.recover(model, truth, start, buf, lights)
    assert loss < 1e-8
    for k, v in HDRP_TRUTH.items():
        np.testing.assert_allclose(getattr(got["hdrp_transmission"], k), v, rtol=1e-3, err_msg=k)


def test_hdrp_thin_recovers_the_transmittance_over_the_remapped_range():
    """Thin mode sees only T(lerp(min, max, 1 − τ)): d and the remap share a length scale the
    image cannot see, and over a finite range the Burley curve has further near-equivalent
    (A, min/d, max/d); the fit reproduces the images and that curve, not the parameters."""
    from difftrans.render.hdrp import burley_transmittance

    buf, lights = _sphere(varying=True)
    model = make_model("transmittance", F.PRIOR, form="hdrp", mode="thin")
    p = model.init(F.PRIOR)
    truth = T.with_fields(p, "hdrp_transmission", **HDRP_TRUTH)
    start = T.with_fields(p, "hdrp_transmission", **HDRP_START)
    got, loss = T.recover(model, truth, start, buf, lights)
    assert loss < 1e-6
    tau = np.linspace(0.1, 0.9, 9)  # the map's range on this screen

    def curve(q):
        tb = q.remap[0] + (q.remap[1] - q.remap[0]) * (1.0 - jnp.asarray(tau, jnp.float32))
        return np.asarray(burley_transmittance(q.tint, q.d, tb))

    want = curve(truth["hdrp_transmission"])
    np.testing.assert_allclose(curve(got["hdrp_transmission"]), want, atol=2e-3 * want.max())
