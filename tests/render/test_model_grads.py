"""Transformations of the models: jit == eager, vmap over lights == a loop, numerical gradient
checks on every parameter of every model, finite gradients at degenerate inputs and parameters,
and no recompilation when only parameter values change."""

from __future__ import annotations

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from jax.test_util import check_grads  # noqa: E402

from difftrans.render.buffers import (  # noqa: E402
    Buffers,
    LightExact,
    LightInput,
    LightMap,
    Screen,
    UVMaps,
    ViewThickness,
)
from difftrans.render.constraints import (  # noqa: E402
    Bounded,
    MonotoneDecreasing,
    MonotoneIncreasing,
    Positive,
    Simplex,
    to_constrained,
    to_unconstrained,
)
from difftrans.render.registry import make_model  # noqa: E402
from tests.configs import PER_MODEL  # noqa: E402
from tests.render import model_fixtures as F  # noqa: E402

CONFIGS = list(F.CONFIGS)
H = W = 8


@pytest.fixture(scope="module")
def base():
    return F.random_case(21, h=H, w=W, kind="spot")


def finite(tree) -> bool:
    return all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree))


# ---------------------------------------------------------------------------------------------
# jit, vmap
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("config", CONFIGS)
def test_declared_passes_suffice(config, base):
    """Tracing on inputs that hold only the declared passes (everything else None) works."""
    buf, li = base
    m = F.make(config)
    b2, l2 = F.strip_passes(m, buf, li)
    out = jax.eval_shape(m, F.params_of(config, seed=1), b2, l2)
    assert out.shape == (H, W, 3)
    # and the stripping is real: with only the screen (no curvature), a model that declared
    # more fails to trace
    if m.passes != {"screen"}:
        b0, l0 = F.strip_passes(frozenset({"screen"}), buf, li)
        with pytest.raises((AttributeError, TypeError, ValueError)):
            jax.eval_shape(m, F.params_of(config, seed=1), b0, l0)


# one configuration per model (eager evaluation is slow to warm up): tests/configs.py's PER_MODEL
@pytest.mark.parametrize("config", sorted(PER_MODEL.values()))
def test_jit_matches_eager(config, base):
    buf, li = base
    m = F.make(config)
    p = F.params_of(config, seed=1)
    b2, l2 = F.strip_passes(m, buf, li)
    eager = m(p, b2, l2)
    jitted = F.render(config, p, buf, li)
    assert eager.shape == (H, W, 3)
    assert finite(eager) and float(jnp.max(jnp.abs(eager))) > 0
    # float32 round-off only (XLA fuses and reorders the jitted arithmetic)
    scale = float(jnp.max(jnp.abs(jitted)))
    np.testing.assert_allclose(np.asarray(eager), np.asarray(jitted), rtol=1e-4, atol=1e-6 * scale)


@pytest.mark.parametrize("config", sorted(PER_MODEL.values()))
def test_render_lights_matches_loop(config):
    # 6 lights: one vectorised batch of LIGHT_BATCH (4) and a remainder of 2
    kinds = ("point", "spot", "directional") * 2
    buf, lights = F.random_case(22, h=H, w=W, kind=kinds, n_lights=len(kinds))
    m = F.make(config)
    p = F.params_of(config, seed=2)
    stack = jax.jit(m.render_lights)(p, buf, lights)
    assert stack.shape == (len(kinds), H, W, 3)
    for i in range(len(kinds)):
        one = F.render(config, p, buf, F.light_index(lights, i))
        np.testing.assert_allclose(np.asarray(stack[i]), np.asarray(one), rtol=1e-4,
                                   atol=1e-6 * float(jnp.max(jnp.abs(one))))
    # the lights differ, so a broadcast of one light's image would not pass
    assert float(jnp.max(jnp.abs(stack[0] - stack[1]))) > 1e-4


@pytest.mark.parametrize("config", CONFIGS)
def test_the_cached_screen_visibility_is_the_computed_one_and_every_reader_declares_it(config, monkeypatch):
    """``Model.with_light_cache`` stores each light's screen visibility at every bias a term
    declares (``Term.shadow_bias``): rendering from the cache gives the images computed without
    it, and no term computes a screen visibility itself once the cache is there (an undeclared
    reader would be recomputed at every fit evaluation)."""
    import difftrans.render.model as M

    kinds = ("point", "spot", "directional")
    buf, lights = F.random_case(23, h=H, w=W, kind=kinds, n_lights=len(kinds))
    m = F.make(config)
    p = F.params_of(config, seed=3)
    want = m.render_lights(p, buf, lights)
    cached = m.with_light_cache(buf, lights)
    assert bool(m.shadow_biases) == any(k.startswith("screen visibility:") for k in (cached.cached or {}))

    def uncached(*a, **k):
        raise AssertionError(f"{config}: a term computed the screen visibility its model did not declare")

    monkeypatch.setattr(M, "_screen_visibility", uncached)
    got = m.render_lights(p, buf, cached)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5,
                               atol=1e-6 * float(jnp.max(jnp.abs(want))))


# ---------------------------------------------------------------------------------------------
# gradients
# ---------------------------------------------------------------------------------------------


# every model and every parameter set (tsd_chart has tsd's parameters; its blur path is checked
# against NumPy in test_model_reference and for finite gradients below)
@pytest.mark.parametrize("config", [c for c in CONFIGS if c != "tsd_chart"])
def test_check_grads_every_parameter(config, base):
    """Reverse-mode gradients of Σ image·w against central differences, in float64, with respect
    to every parameter leaf of the model at a random valid point."""
    buf, li = base
    m = F.make(config)
    p = F.params_of(config, seed=3)
    with jax.enable_x64(True):
        b64, l64, p64 = F.to_f64((buf, li, p))
        # jitted: compiled once for the values and once for the VJP (both persist in the JAX
        # compilation cache between runs)
        f = jax.jit(lambda q: F.weighted(m)(q, b64, l64)[0])
        check_grads(f, (p64,), order=1, modes=["rev"], eps=1e-6, atol=1e-6, rtol=1e-5)


def _backlit(buf, li):
    """The same inputs with the light moved behind the object as the camera sees it (the camera
    looks down −z): view-dependent back-light lobes (Frostbite's v·−l) are zero under ``base``'s
    light, which stands on the camera's side."""
    pos = jnp.asarray([5.0, 10.0, -50.0], jnp.float32)
    return buf, _li(li, light=li.light._replace(position=pos, direction=-pos / jnp.linalg.norm(pos)))


@pytest.mark.parametrize("config", CONFIGS)
def test_every_parameter_scalar_reaches_the_image(config, base):
    buf, li = base
    p = F.params_of(config, seed=4)
    (_, img), g = F.compiled(config)(p, buf, li)
    # a scalar with no effect under base's light must reach the image lit from behind
    (_, _), g_back = F.compiled(config)(p, *_backlit(buf, li))
    for (path, leaf), back in zip(jax.tree_util.tree_leaves_with_path(g), jax.tree.leaves(g_back),
                                  strict=True):
        leaf, back = np.asarray(leaf), np.asarray(back)
        assert np.all(np.isfinite(leaf)) and np.all(np.isfinite(back)), path
        assert np.all((leaf != 0) | (back != 0)), \
            f"{config}: parameter {jax.tree_util.keystr(path)} has zero gradient {leaf}"


def _screen(s: Screen, **kw) -> Screen:
    f = {n: getattr(s, n) for n in ("mask", "position", "normal", "geo_normal", "uv", "view",
                                    "distance", "curvature", "depth", "focal",
                                    "local_thickness")}
    return Screen(**(f | kw), supersample=s.supersample)


def _uv(u: UVMaps, **kw) -> UVMaps:
    f = {n: getattr(u, n) for n in ("mask", "position", "normal", "chart", "dilate", "texels_per_mm",
                                    "stretch", "texel_ref", "density_range", "groups", "curvature")}
    return UVMaps(**(f | kw))


def _buffers(b: Buffers, **kw) -> Buffers:
    f = {"screen": b.screen, "view_thickness": b.view_thickness, "uv": b.uv, "eta": b.eta,
         "roughness": b.roughness, "specular": b.specular}
    return Buffers(**(f | kw))


def _li(li: LightInput, **kw) -> LightInput:
    f = {"light": li.light, "depth_map": li.depth_map, "shadow_map": li.shadow_map,
         "exact": li.exact, "backdrop": li.backdrop}
    return LightInput(**(f | kw))


def _maps(lm: LightMap, depth) -> LightMap:
    return LightMap(depth, lm.normal, lm.view_proj, lm.origin, lm.axis, lm.ortho, lm.far, lm.uv)


def degenerate_inputs(buf: Buffers, li: LightInput) -> dict:
    """Same shapes as ``buf``/``li`` (no recompilation), degenerate contents."""
    s, uv = buf.screen, buf.uv
    lp = li.light.position
    to_l = F.unit(np.asarray(lp - s.position))
    to_l_uv = F.unit(np.asarray(lp - uv.position))
    m3 = s.mask[..., None]
    rnd = np.random.default_rng(0).normal(size=to_l.shape)
    graze = F.unit(np.cross(to_l, rnd))
    graze_uv = F.unit(np.cross(to_l_uv, np.random.default_rng(1).normal(size=to_l_uv.shape)))
    zeros = jnp.zeros_like(s.mask)
    out = {
        "back_facing": (_buffers(buf, screen=_screen(s, normal=jnp.asarray(-to_l, jnp.float32) * m3),
                                 uv=_uv(uv, normal=jnp.asarray(-to_l_uv, jnp.float32))), li),
        "grazing": (_buffers(buf, screen=_screen(s, normal=jnp.asarray(graze, jnp.float32) * m3),
                             uv=_uv(uv, normal=jnp.asarray(graze_uv, jnp.float32))), li),
        "empty_mask": (_buffers(buf, screen=Screen(
            mask=zeros, position=jnp.zeros_like(s.position), normal=jnp.zeros_like(s.normal),
            geo_normal=jnp.zeros_like(s.normal), uv=jnp.zeros_like(s.uv),
            view=jnp.zeros_like(s.view), distance=zeros, curvature=zeros, depth=zeros,
            focal=s.focal, local_thickness=zeros, supersample=s.supersample)), li),
        "empty_atlas": (_buffers(buf, uv=_uv(uv, mask=jnp.zeros_like(uv.mask),
                                             chart=-jnp.ones_like(uv.chart),
                                             groups=jnp.zeros_like(uv.groups))), li),
        "zero_thickness": (_buffers(buf, view_thickness=ViewThickness(
            jnp.zeros_like(zeros), buf.view_thickness.opaque_depth, jnp.ones_like(zeros))),
            _li(li, exact=LightExact(zeros, zeros, jnp.ones_like(zeros)),
                depth_map=_maps(li.depth_map, jnp.full_like(li.depth_map.depth, li.depth_map.far)))),
        "beyond_ramp": (_buffers(buf, view_thickness=ViewThickness(
            jnp.full_like(zeros, 1e3), buf.view_thickness.opaque_depth, jnp.ones_like(zeros))),
            _li(li, exact=LightExact(jnp.full_like(zeros, 1e3), jnp.full_like(zeros, 1e3), zeros),
                depth_map=_maps(li.depth_map, jnp.zeros_like(li.depth_map.depth)))),
        "light_on_surface": (buf, _li(li, light=li.light._replace(
            position=s.position.reshape(-1, 3)[int(np.argmax(np.asarray(s.mask).reshape(-1)))]))),
        "zero_view_vectors": (_buffers(buf, screen=_screen(s, view=jnp.zeros_like(s.view))), li),
    }
    return out


def boundary_params(model, params, high: bool):
    """Every leaf at the edge of its constraint: Positive at its floor (widths → 0: blur becomes
    the identity) or large, Unit at 0 or 1 (wrap 0 and 1, mix 0 and 1), ramps flat at 0 or
    steep, simplex weights one-hot."""
    def edge(c, x):
        x = jnp.asarray(x)
        if isinstance(c, Positive):
            return jnp.full_like(x, 1e3 if high else c.floor)
        if isinstance(c, Bounded):
            return jnp.full_like(x, c.hi if high else c.lo)
        if isinstance(c, MonotoneDecreasing):
            return jnp.ones_like(x) if high else jnp.zeros_like(x)
        if isinstance(c, MonotoneIncreasing):
            return jnp.cumsum(jnp.ones_like(x) * 10.0, axis=0) if high else jnp.zeros_like(x)
        if isinstance(c, Simplex):
            return jnp.zeros_like(x).at[-1 if high else 0].set(1.0)
        return x
    return jax.tree.map(edge, model.constraints, params, is_leaf=lambda c: hasattr(c, "forward"))


@pytest.mark.parametrize("config", CONFIGS)
def test_finite_gradients_at_degenerate_inputs(config, base):
    buf, li = base
    m = F.make(config)
    p = F.params_of(config, seed=5)
    fn = F.compiled(config)
    cases = {name: (b, l, p) for name, (b, l) in degenerate_inputs(buf, li).items()}
    cases["params_low"] = (buf, li, boundary_params(m, p, False))
    cases["params_high"] = (buf, li, boundary_params(m, p, True))
    # widths → 0 together with zero thickness and grazing light
    zb, zl = degenerate_inputs(buf, li)["zero_thickness"]
    cases["params_low_zero_thickness"] = (zb, zl, boundary_params(m, p, False))
    for name, (b, l, q) in cases.items():
        (loss, img), g = fn(q, b, l)
        assert finite(img), f"{config}/{name}: non-finite image"
        assert finite(g), f"{config}/{name}: non-finite gradient {g}"
    # an empty mask draws nothing (fog: the backdrop), and nothing depends on the parameters
    (_, img), g = fn(p, *degenerate_inputs(buf, li)["empty_mask"])
    expect = li.backdrop if m.over_backdrop else jnp.zeros_like(img)
    np.testing.assert_allclose(np.asarray(img), np.asarray(expect), atol=1e-7)
    assert all(np.all(np.asarray(x) == 0.0) for x in jax.tree.leaves(g))


# every constraint class with its options (Unit, Positive floors, MonotoneIncreasing,
# MonotoneDecreasing plain and unit, Simplex): the first configuration holding each
@pytest.mark.parametrize("config", F.one_per_constraint())
def test_finite_gradients_through_constraints_at_extreme_unconstrained_values(config, base):
    """The fitter's view: d image / d u through to_constrained, for u = ±30 (saturated
    softplus/sigmoid/softmax/cumprod)."""
    buf, li = base
    m = F.make(config)
    u0 = to_unconstrained(m.constraints, F.params_of(config, seed=6))
    for val in (-30.0, 30.0):
        u = jax.tree.map(lambda x: jnp.full_like(x, val), u0)  # noqa: B023
        q, pullback = jax.vjp(lambda uu: to_constrained(m.constraints, uu), u)
        (_, img), gq = F.compiled(config)(q, buf, li)
        (gu,) = pullback(gq)
        assert finite(q) and finite(img) and finite(gu), (config, val)


# ---------------------------------------------------------------------------------------------
# compilation
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("config", ["lambert", "tsd"])
def test_no_retrace_for_new_parameter_values(config, base):
    buf, li = base
    m = F.make(config)
    traces = []

    def f(params, buffers, light):
        traces.append(1)  # runs only while tracing
        return m(params, buffers, light)

    jf = jax.jit(f)
    a = jf(F.params_of(config, seed=7), buf, li)
    b = jf(F.params_of(config, seed=8), buf, li)
    c = jf(m.init(F.PRIOR), buf, li)
    jax.block_until_ready((a, b, c))
    assert len(traces) == 1 and jf._cache_size() == 1
    assert float(jnp.max(jnp.abs(a - b))) > 0  # the values did change
    # new light values (same shapes) do not retrace either
    jf(F.params_of(config, seed=7), buf, F.random_light_input(np.random.default_rng(3), (H, W),
                                                               "directional"))
    assert len(traces) == 1
    # a different buffer shape must retrace (the counter works)
    jf(F.params_of(config, seed=7), *F.random_case(2, h=4, w=4))
    assert len(traces) == 2


def test_model_as_static_argument_is_compiled_once_per_configuration(base):
    buf, li = base
    render = jax.jit(lambda model, params, buffers, light: model(params, buffers, light),
                     static_argnums=0)
    a, b = F.make("wrap_energy_shadow"), F.make("wrap_energy_shadow")  # separately built, equal
    assert a is not b and a == b and hash(a) == hash(b)
    p = F.params_of("wrap_energy_shadow", seed=1)
    render(a, p, buf, li)
    render(b, F.params_of("wrap_energy_shadow", seed=2), buf, li)
    assert render._cache_size() == 1
    # the same structure given with default options spelled out or left out: no new trace
    render(make_model("wrap", F.PRIOR, variant="energy"), p, buf, li)
    assert render._cache_size() == 1
    render(make_model("wrap", F.PRIOR, variant="energy", shadows=False), p, buf, li)  # new trace
    assert render._cache_size() == 2
