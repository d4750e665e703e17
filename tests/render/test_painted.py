"""Fitted painted maps (:mod:`difftrans.render.painted`) against independent references.

References: the parent trick itself (depth-map transmission, :mod:`difftrans.render.depthmap`)
rendered by its own term — maps ≡ 1 give its image; a constant density m is its thickness scaled
by m, which for each profile is the parent at rescaled parameters (a ramp over t_max / m, σ·m,
d / m) — and a NumPy re-implementation of the formula written out here (maps stored as images,
row = v, column = u, sampled by the fixtures' NumPy bilinear filter; depth-map thickness, light
and Fresnel from the fixtures' NumPy versions). Also: a map region changes only the pixels whose
uv reads it, the smoothness penalty against hand-computed finite differences, jit == eager, the
light stack == a loop, gradients against central differences, finite values and gradients at
degenerate inputs, option refusals, and the exported textures' round trip.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from difftrans.render.model import Model, shade_inputs
from difftrans.render.nesting import nest_params, nesting_notes
from difftrans.render.painted import (
    INTERIOR,
    map_lookup,
    painted_term,
    smoothness_residuals,
)
from difftrans.render.registry import make_model, parent_model
from tests.render import model_fixtures as F

H = W = 12

#: model options of the cases below (label -> options of the ``painted`` model)
CASES = {
    "ramp": {"map_size": 4, "ramp_size": 5, "shadows": False},
    "ramp_layers": {"map_size": 3, "ramp_size": 4, "layers": 2, "monotone": False, "shadows": False},
    "exp_fresnel": {"profile": "exp", "fresnel": True, "front": "lambert", "map_size": 5,
                    "shadows": False},
    "burley_layers_nearest": {"profile": "burley", "layers": 2, "filtering": "nearest",
                              "map_size": 2, "shadows": False},
}


@pytest.fixture(scope="module")
def base():
    return F.random_case(41, h=H, w=W, kind="point")


def _model(label):
    return make_model("painted", F.PRIOR, **CASES[label])


def _term(label):
    return _model(label).term("painted_maps")


def _random(term, seed, scale=0.5):
    return Model("one", (term,)).random_init(jax.random.key(seed), F.PRIOR, scale)[term.name]


def _render_term(term, p, buffers, light):
    return np.asarray(jax.jit(lambda q, b, li: term.render(q, b, li, shade_inputs(b, li)))(
        p, buffers, light), np.float64)


def _parent_term(term, **changes):
    """The parent's depth-map transmission term with the painted term's options (and changes)."""
    from difftrans.render.depthmap import TRANSMISSION

    o = term.options
    keep = {k: o[k] for k in ("profile", "t_max", "monotone", "fresnel", "bias", "filtering")}
    if o["profile"] == "ramp":
        keep["ramp_size"] = o["ramp_size"]
    return TRANSMISSION.make(**(keep | changes))


def _far_map(light):
    """The light's depth map with every texel at ``far``: zero depth-map thickness everywhere."""
    lm = light.depth_map
    return dataclasses.replace(light, depth_map=dataclasses.replace(
        lm, depth=jnp.full_like(lm.depth, lm.far)))


# ---------------------------------------------------------------------------------------------
# the parent trick
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("label", sorted(CASES))
def test_unit_maps_render_the_parent_trick(label):
    """The registry's parent is the depth-map model with the same profile and front; nested, the
    maps are 1 (the interior layer at zero) and the image is the parent's to float precision."""
    child = _model(label)
    parent = parent_model(child, F.PRIOR)
    assert parent.name == "depthmap" and not nesting_notes(child, parent)
    assert [t.kind for t in parent.terms][-1] == "transmission"
    buffers, lights = F.random_case(42, h=H, w=W, kind=("point", "spot"), n_lights=2)
    pp = parent.random_init(jax.random.key(3), F.PRIOR, 0.5)
    pc = nest_params(child, parent, pp, F.PRIOR)
    q = pc["painted_maps"]
    layers = child.term("painted_maps").options["layers"]
    for pre in ("", INTERIOR)[:layers]:
        assert np.all(np.asarray(getattr(q, pre + "density")) == 1.0)
        assert np.all(np.asarray(getattr(q, pre + "tint")) == 1.0)
    if layers == 2:  # the interior layer is switched off
        amp = q.interior_ramp if child.term("painted_maps").options["profile"] == "ramp" \
            else q.interior_amplitude
        assert np.all(np.asarray(amp) == 0.0)
    want = np.asarray(jax.jit(parent.render_lights)(pp, buffers, lights), np.float64)
    got = np.asarray(jax.jit(child.render_lights)(pc, buffers, lights), np.float64)
    peak = np.abs(want).max()
    assert peak > 0
    assert np.abs(got - want).max() <= 1e-6 * peak


def test_own_initial_guess_is_the_parent_guess_with_unit_maps(base):
    buffers, light = base
    term = _term("ramp")
    parent = _parent_term(term)
    p = term.init(F.PRIOR)
    assert np.all(np.asarray(p.density) == 1.0) and np.all(np.asarray(p.tint) == 1.0)
    want = _render_term(parent, parent.init(F.PRIOR), buffers, light)
    got = _render_term(term, p, buffers, light)
    assert np.abs(want).max() > 0
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7 * np.abs(want).max())


@pytest.mark.parametrize("label", ["ramp", "exp_fresnel", "burley_layers_nearest"])
@pytest.mark.parametrize("m", [0.4, 2.5])
def test_constant_density_scales_the_thickness(label, m, base):
    """A density map ≡ m reads T(m t): the parent at its thickness scaled by m, which is the parent
    with a ramp spanning t_max / m, an extinction σ m, or a Burley width d / m."""
    buffers, light = base
    term = _term(label)
    o = term.options
    p = _random(term, 5)
    k = o["map_size"]
    upd = {"density": jnp.full((k, k), m, jnp.float32), "tint": jnp.ones((k, k, 3), jnp.float32)}
    if o["layers"] == 2:  # the interior layer contributes nothing here
        upd[INTERIOR + "tint"] = jnp.zeros((k, k, 3), jnp.float32)
    p = p._replace(**upd)
    if o["profile"] == "ramp":
        parent, pp = _parent_term(term, t_max=o["t_max"] / m), (p.ramp,)
    elif o["profile"] == "exp":
        parent, pp = _parent_term(term), (p.amplitude, p.sigma * m)
    else:
        parent, pp = _parent_term(term), (p.amplitude, p.d / m)
    want = _render_term(parent, type(parent.params)(*pp), buffers, light)
    got = _render_term(term, p, buffers, light)
    peak = np.abs(want).max()
    assert peak > 0
    assert np.abs(got - want).max() <= 2e-6 * peak
    # and it differs from the unscaled trick where light goes through
    unscaled = _render_term(term, p._replace(density=jnp.ones((k, k), jnp.float32)), buffers, light)
    assert np.abs(unscaled - got).max() > 1e-3 * peak


# ---------------------------------------------------------------------------------------------
# an independent NumPy reference with varying maps
# ---------------------------------------------------------------------------------------------


def _np_map(m, uv):
    """Bilinear, clamp-to-edge lookup of a parameter map [K_u, K_v(, C)] stored as an image
    (rows = v, columns = u; texel centres at (i + ½)/K)."""
    img = np.swapaxes(np.asarray(m, float), 0, 1)
    rows, cols = img.shape[:2]
    xy = np.stack([uv[..., 0] * cols - 0.5, uv[..., 1] * rows - 0.5], -1)
    return F.np_bilinear(img, xy, "clamp")


def _np_profile(p, pre, profile, t, t_max):
    tt = t[..., None]
    if profile == "ramp":
        return F.np_ramp(np.asarray(getattr(p, pre + "ramp")), t, 0.0, t_max)
    a = np.asarray(getattr(p, pre + "amplitude"), float)
    if profile == "exp":
        return a * np.exp(-np.asarray(getattr(p, pre + "sigma"), float) * tt)
    d = np.asarray(getattr(p, pre + "d"), float)
    return 0.25 * a * (np.exp(-tt / d) + 3.0 * np.exp(-tt / (3.0 * d)))


def _np_painted(term, p, buffers, light):
    o = term.options
    s = F.np_screen(buffers)
    pos, uv = s["position"], s["uv"]
    t = F.np_depth_thickness(light.depth_map, pos, o["bias"], o["filtering"])
    wi, e = F.np_incident(light.light, pos)
    out = 0.0
    for pre in ("", INTERIOR)[:o["layers"]]:
        m = _np_map(getattr(p, pre + "density"), uv)
        out = out + _np_map(getattr(p, pre + "tint"), uv) * _np_profile(p, pre, o["profile"], m * t,
                                                                         o["t_max"])
    if o["fresnel"]:
        n_in = F.np_entry_normal(light.depth_map, pos)
        t_in = 1.0 - F.np_fresnel(np.abs(np.sum(n_in * wi, -1)), buffers.eta)
        t_out = 1.0 - F.np_fresnel(np.abs(np.sum(s["normal"] * s["view"], -1)), buffers.eta)
        out = out * (t_in * t_out)[..., None]
    return s["mask"][..., None] * out * e / np.pi


@pytest.mark.parametrize("label", sorted(CASES))
def test_matches_the_numpy_formula_with_random_maps(label, base):
    buffers, light = base
    term = _term(label)
    p = _random(term, 7, 0.6)
    assert np.ptp(np.asarray(p.density)) > 0.1 and np.ptp(np.asarray(p.tint)) > 0.1
    want = _np_painted(term, p, buffers, light)
    got = _render_term(term, p, buffers, light)
    peak = np.abs(want).max()
    assert peak > 0
    assert np.abs(got - want).max() <= 2e-5 * peak


def test_map_lookup_texel_convention():
    """Texel (i, j) of a [K_u, K_v] map is read exactly at uv ((i + ½)/K_u, (j + ½)/K_v), u along
    axis 0; between centres the filter is linear, and beyond the outer centres it clamps."""
    m = jnp.asarray(np.arange(12, dtype=np.float32).reshape(4, 3))  # K_u = 4, K_v = 3
    for i in range(4):
        for j in range(3):
            uv = jnp.asarray([(i + 0.5) / 4, (j + 0.5) / 3], jnp.float32)
            assert float(map_lookup(m, uv)) == pytest.approx(float(m[i, j]), abs=1e-5)
    mid = float(map_lookup(m, jnp.asarray([1.0 / 4, 0.5 / 3], jnp.float32)))  # halfway i = 0, 1
    assert mid == pytest.approx(0.5 * (float(m[0, 0]) + float(m[1, 0])), abs=1e-5)
    assert float(map_lookup(m, jnp.asarray([0.0, 0.0], jnp.float32))) == pytest.approx(0.0)
    assert float(map_lookup(m, jnp.asarray([1.0, 1.0], jnp.float32))) == pytest.approx(11.0)


@pytest.mark.parametrize("which", ["tint", "density"])
def test_a_map_region_changes_only_the_pixels_whose_uv_reads_it(which, base):
    """Texels i ≥ K/2 along u set to 0: pixels whose bilinear taps all lie below K/2 (u < (K/2 −
    ½)/K) keep the unit-map image; pixels reading only the region (u > (K/2 + ½)/K) go dark
    (tint 0) or see zero thickness, T(0) (density 0), and the change is real there."""
    buffers, light = base
    term = _term("ramp")
    k = term.options["map_size"]
    p = _random(term, 9)
    p = p._replace(density=jnp.ones((k, k), jnp.float32), tint=jnp.ones((k, k, 3), jnp.float32))
    region = p._replace(**{which: getattr(p, which).at[k // 2:].set(0.0)})
    ones = _render_term(term, p, buffers, light)
    got = _render_term(term, region, buffers, light)
    u = np.asarray(buffers.screen.uv)[..., 0]
    mask = np.asarray(buffers.screen.mask) > 0
    outside = mask & (u < (k / 2 - 0.5) / k)
    inside = mask & (u > (k / 2 + 0.5) / k)
    assert outside.sum() >= 10 and inside.sum() >= 10
    np.testing.assert_array_equal(got[outside], ones[outside])
    if which == "tint":
        expect = np.zeros_like(got)
    else:  # zero thickness: the image of a depth map at far everywhere
        expect = _render_term(term, p, buffers, _far_map(light))
    np.testing.assert_allclose(got[inside], expect[inside], rtol=1e-6, atol=1e-9)
    assert np.abs(got[inside] - ones[inside]).max() > 1e-3 * np.abs(ones).max()


# ---------------------------------------------------------------------------------------------
# the smoothness penalty
# ---------------------------------------------------------------------------------------------


def test_smoothness_penalty_is_the_hand_computed_finite_difference():
    lam = 0.37
    term = painted_term(map_size=3, smooth_maps=lam)
    dens = np.array([[1.0, 2.0, 0.5], [0.0, 1.5, 3.0], [2.0, 2.0, 1.0]])
    tint = np.random.default_rng(0).uniform(0.0, 2.0, (3, 3, 3))
    p = term.init(F.PRIOR)._replace(density=jnp.asarray(dens, jnp.float32),
                                    tint=jnp.asarray(tint, jnp.float32))
    total = 0.0
    for m in (dens, tint):
        for i in range(3):
            for j in range(3):
                if i + 1 < 3:
                    total += np.sum((m[i + 1, j] - m[i, j]) ** 2)  # along u
                if j + 1 < 3:
                    total += np.sum((m[i, j + 1] - m[i, j]) ** 2)  # along v
    r = np.asarray(term.penalty(p), np.float64)
    # per map 2·K·(K − 1) differences (× 3 channels for the tint)
    assert r.shape == (2 * 3 * 2 + 2 * 3 * 2 * 3,)
    assert np.sum(r**2) == pytest.approx(lam * total, rel=1e-5)
    assert float(Model("x", (term,)).penalty({term.name: p})) == pytest.approx(lam * total, rel=1e-5)
    # constant maps cost nothing; the residuals are linear in the maps
    flat = p._replace(density=jnp.full((3, 3), 4.0), tint=jnp.full((3, 3, 3), 0.2))
    assert np.all(np.asarray(term.penalty(flat)) == 0.0)
    np.testing.assert_allclose(np.asarray(smoothness_residuals([2.0 * jnp.asarray(dens)], lam)),
                               2.0 * np.asarray(smoothness_residuals([jnp.asarray(dens)], lam)),
                               rtol=1e-6)
    # two layers: the interior maps are penalised too; a zero weight declares no penalty
    two = painted_term(map_size=3, layers=2, smooth_maps=lam)
    q = two.init(F.PRIOR)._replace(interior_density=jnp.asarray(dens, jnp.float32))
    assert np.sum(np.asarray(two.penalty(q), np.float64) ** 2) == pytest.approx(
        lam * np.sum(np.diff(dens, axis=0) ** 2) + lam * np.sum(np.diff(dens, axis=1) ** 2), rel=1e-5)
    assert painted_term(smooth_maps=0.0).penalty is None


# ---------------------------------------------------------------------------------------------
# transformations, gradients, degenerate inputs
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("label", ["ramp_layers", "exp_fresnel", "burley_layers_nearest"])
def test_gradients_match_central_differences(label):
    buffers, light = F.random_case(44, h=6, w=6, kind="spot")
    term = _term(label)
    p = _random(term, 3, 0.4)
    with jax.enable_x64(True):
        b64, l64, p64 = F.to_f64((buffers, light, p))
        sh = shade_inputs(b64, l64)
        w = jnp.linspace(0.5, 1.5, 3)
        f = jax.jit(lambda q: jnp.sum(term.render(q, b64, l64, sh) * w)
                    + jnp.sum(term.penalty(q) ** 2))
        check_grads(f, (p64,), order=1, modes=["rev", "fwd"], eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("label", ["ramp_layers", "exp_fresnel"])
def test_degenerate_inputs_are_finite(label, base):
    buffers, light = base
    term = _term(label)
    p = _random(term, 5)
    s = buffers.screen
    cases = {
        "zero_thickness": (buffers, _far_map(light)),
        "no_light": (buffers, dataclasses.replace(light, light=light.light._replace(
            intensity=jnp.zeros(3, jnp.float32)))),
        "uv_outside_the_atlas": (dataclasses.replace(buffers, screen=dataclasses.replace(
            s, uv=s.uv * 3.0 - 1.0)), light),
        "empty_mask": (dataclasses.replace(buffers, screen=dataclasses.replace(
            s, mask=jnp.zeros_like(s.mask))), light),
    }
    k = term.options["map_size"]
    zero_maps = p._replace(density=jnp.zeros((k, k), jnp.float32))
    for name, (b, li) in cases.items():
        def f(q, b=b, li=li):
            img = term.render(q, b, li, shade_inputs(b, li))
            return jnp.sum(img), img

        for q in (p, zero_maps):
            (_, img), g = jax.jit(jax.value_and_grad(f, has_aux=True))(q)
            assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves((img, g))), name
            if name in ("no_light", "empty_mask"):
                assert float(jnp.max(jnp.abs(img))) == 0.0, name
            if name == "zero_thickness":  # nothing to scale: the density maps get no gradient
                assert float(jnp.max(jnp.abs(g.density))) == 0.0
    # the off hook switches the term off exactly
    off = term.spec.off(term, F.PRIOR)
    assert float(jnp.max(jnp.abs(term.render(off, buffers, light, shade_inputs(buffers, light))))) == 0.0


# ---------------------------------------------------------------------------------------------
# options
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("opts,match", [
    ({"map_size": 1}, r"map_size: must be in 2\.\.64"),
    ({"map_size": 2.5}, r"map_size: expected a whole number"),
    ({"layers": 3}, r"layers: must be in 1\.\.2"),
    ({"smooth_maps": -1.0}, r"smooth_maps: must be in 0\.\.1e\+08"),
    ({"profile": "gauss"}, r"profile: use one of ramp, exp, burley"),
    ({"front": "lambert", "wrap_variant": "energy"}, r"wrap_variant: applies only when front = 'wrap'"),
])
def test_option_refusals_name_the_field(opts, match):
    with pytest.raises(ValueError, match=match):
        make_model("painted", F.PRIOR, **opts)


def test_factory_refusals_name_the_field():
    with pytest.raises(ValueError, match="map_size"):
        painted_term(map_size=1)
    with pytest.raises(ValueError, match="layers"):
        painted_term(layers=3)
    with pytest.raises(ValueError, match="smooth_maps"):
        painted_term(smooth_maps=-0.5)
    # a parent with another profile or thickness source is not taken over silently
    term = _term("ramp")
    from difftrans.render.depthmap import TRANSMISSION

    other = TRANSMISSION.make(profile="exp")
    with pytest.raises(ValueError, match="profile"):
        term.spec.nest["transmission"].make(term, other, other.init(F.PRIOR))


def test_parameter_counts_and_options_round_trip():
    m = make_model("painted", F.PRIOR)
    t = m.term("painted_maps")
    assert t.options["map_size"] == 16 and t.options["layers"] == 1
    # wrap 3 + 3, ramp 8 × 3, density 16², tint 16² × 3
    assert m.n_params() == 6 + 24 + 256 + 768
    two = make_model("painted", F.PRIOR, layers=2, profile="exp", map_size=4, front="lambert")
    assert two.n_params() == 3 + 2 * (3 + 3 + 16 + 48)
    assert make_model("painted", **two.options) == two


# ---------------------------------------------------------------------------------------------
# export: the maps as textures
# ---------------------------------------------------------------------------------------------


def test_textures_round_trip_and_shader_reads_them(tmp_path, base):
    from difftrans.export import (
        engine_mapping,
        export_loaded,
        params_document_for,
        parse_params,
        reimport,
    )
    from difftrans.export.codegen import GLSL
    from difftrans.export.shaders import shader_source

    buffers, light = base
    model = _model("ramp_layers")
    params = model.random_init(jax.random.key(11), F.PRIOR, 0.5)
    lp = parse_params(params_document_for(model, params))
    export_loaded(lp, "textures", tmp_path)
    names = {p.name for p in tmp_path.iterdir()}
    for stem in ("painted_maps_density", "painted_maps_tint", "painted_maps_interior_tint",
                 "painted_maps_ramp", "painted_maps_interior_ramp"):
        assert {f"{stem}.linear16.png", f"{stem}.linear.exr"} <= names
    ref = np.asarray(model(params, buffers, light), np.float64)
    m2, p2, tables = reimport(str(tmp_path), "exr")
    assert m2 == model
    got = np.asarray(m2(p2, buffers, light, m2.prepare(p2, buffers) | tables), np.float64)
    assert np.abs(got - ref).max() <= 1e-6 * np.abs(ref).max()
    src = shader_source(lp, GLSL)
    for sampler in ("dt_painted_maps_density", "dt_painted_maps_tint", "dt_painted_maps_interior_tint"):
        assert sampler in src.textures
    assert "dt_term_painted_maps" in src.code and "s.uv" in src.code
    doc = engine_mapping(lp)
    assert any("painted_maps" in line for line in doc["does_not_map"])
