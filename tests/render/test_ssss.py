"""Separable screen-space SSS (:mod:`difftrans.render.ssss`) against independent references: the
reference implementation's published preset kernels (SeparableSSS.h), a NumPy re-implementation
of its kernel builder and of the two blur passes written from the paper/reference formulas, the
exact Burley marginal (SciPy quadrature of K0), a direct 2D convolution on a flat depth, the
depth-edge and silhouette behaviour, jit/vmap, degenerate inputs, and recovery of known
parameters from a synthetic target rendered by the model."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from difftrans.render import ssss
from difftrans.render.buffers import Buffers, Screen
from difftrans.render.constraints import to_constrained, to_unconstrained
from difftrans.render.registry import make_model
from tests.render import model_fixtures as F

# ---------------------------------------------------------------------------------------------
# NumPy references (written from the formulas, not from the module)
# ---------------------------------------------------------------------------------------------

#: d'Eon & Luebke's skin fit, red channel, without the narrowest Gaussian (SeparableSSS.cpp
#: ``profile``; /work/shared/references.md)
NP_V = np.array([0.0484, 0.187, 0.567, 1.99, 7.41])
NP_A = np.array([0.100, 0.118, 0.113, 0.358, 0.078])


def np_calculate_kernel(n, strength, falloff):
    """The reference's calculateKernel: (offsets [n] ascending, weights [n, 3])."""
    rng = 3.0 if n > 20 else 2.0
    o = np.array([-rng + i * 2 * rng / (n - 1) for i in range(n)])
    off = np.array([rng * (-1.0 if x < 0 else 1.0) * abs(x**2) / rng**2 for x in o])
    w = np.zeros((n, 3))
    for i in range(n):
        w0 = abs(off[i] - off[i - 1]) if i > 0 else 0.0
        w1 = abs(off[i] - off[i + 1]) if i < n - 1 else 0.0
        for c in range(3):
            rr = off[i] / (0.001 + falloff[c])
            w[i, c] = (w0 + w1) / 2 * np.sum(NP_A * np.exp(-rr * rr / (2 * NP_V)) / (2 * 3.14 * NP_V))
    w /= w.sum(0)
    s = np.asarray(strength, float)
    w *= s
    w[n // 2] += 1.0 - s
    return off, w


def np_texel(img, depth, mask, r, i, cm, zm, width, corr):
    """A tap texel of row r: off the frame or the object -> the centre colour, else lerped to it."""
    if 0 <= i < mask.shape[1] and mask[r, i] > 0:
        s = min(max(corr * abs(depth[r, i] - zm) / width, 0.0), 1.0)
        return (1 - s) * img[r, i] + s * cm
    return cm


def np_pass(img, depth, mask, step, off, w, width, corr, reference_bilinear=False):
    """One horizontal pass, pixel by pixel. ``reference_bilinear``: as SeparableSSS.h's
    follow-surface does it (filter colour and depth first, then lerp by the filtered depth)."""
    h, wd = mask.shape
    out = np.zeros_like(img)
    for r in range(h):
        for c in range(wd):
            if mask[r, c] <= 0:
                continue
            cm, zm = img[r, c], depth[r, c]
            acc = np.zeros(3)
            for k in range(len(off)):
                x = c + off[k] * step[r, c]
                i0 = int(np.floor(x))
                f = x - i0
                if reference_bilinear:
                    col = lambda i: img[r, i] if 0 <= i < wd else cm  # noqa: E731, B023
                    dep = lambda i: depth[r, i] if 0 <= i < wd else zm  # noqa: E731, B023
                    ct = (1 - f) * col(i0) + f * col(i0 + 1)
                    zt = (1 - f) * dep(i0) + f * dep(i0 + 1)
                    s = min(max(corr * abs(zt - zm) / width, 0.0), 1.0)
                    tap = (1 - s) * ct + s * cm
                else:
                    tap = ((1 - f) * np_texel(img, depth, mask, r, i0, cm, zm, width, corr)
                           + f * np_texel(img, depth, mask, r, i0 + 1, cm, zm, width, corr))
                acc += w[k] * tap
            out[r, c] = acc
    return out


def np_ssss(img, depth, mask, focal, off, w, width, corr, reference_bilinear=False):
    """Horizontal then vertical pass; step = (width / 3) · focal / depth per kernel unit."""
    step = width / 3.0 * focal / np.where(mask > 0, np.maximum(depth, 1e-3), 1.0)
    h = np_pass(img, depth, mask, step, off, w, width, corr, reference_bilinear)
    t = lambda a: np.swapaxes(a, 0, 1)  # noqa: E731
    return t(np_pass(t(h), t(depth), t(mask), t(step), off, w, width, corr, reference_bilinear))


def screen_of(mask, depth, focal) -> Screen:
    """A screen with what the blur reads (mask, linear depth, focal length); zeros elsewhere."""
    h, w = mask.shape
    z3 = jnp.zeros((h, w, 3), jnp.float32)
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return Screen(mask=f(mask), position=z3, normal=z3, geo_normal=z3, uv=z3[..., :2], view=z3,
                  distance=f(depth), depth=f(depth), focal=f(focal))


def params(profile="gaussians", strength=(0.6, 0.45, 0.3), falloff=(0.9, 0.5, 0.3), d=(1.0, 0.5, 0.3),
           width=4.0):
    f = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    if profile == "gaussians":
        return ssss.GaussiansSSSS(f([0.5, 0.4, 0.3]), f(strength), f(falloff), f([width]))
    return ssss.BurleySSSS(f([0.5, 0.4, 0.3]), f(strength), f(d), f([width]))


_blur = jax.jit(ssss.ssss_blur, static_argnames=("correction",))


def blur(img, screen, p, profile, taps, correction):
    w = ssss.kernel_weights(p, profile, taps)
    return np.asarray(_blur(jnp.asarray(img, jnp.float32), screen, w,
                            jnp.asarray(ssss.tap_offsets(taps), jnp.float32), p.width[0],
                            correction=correction)), np.asarray(w, np.float64)


# ---------------------------------------------------------------------------------------------
# the kernel
# ---------------------------------------------------------------------------------------------

#: SeparableSSS.h's preset kernels (SSSS_QUALITY 0, 1, 2; strength 0.48/0.41/0.28, falloff
#: 1/0.37/0.3), printed to 6 significant digits: offset -> (R, G, B) for the centre, the nearest
#: and the outermost tap
PRESETS = {
    11: {0.0: (0.560479, 0.669086, 0.784728), 0.08: (0.0771802, 0.113491, 0.0793803),
         2.0: (0.00471691, 0.000184771, 5.07566e-005)},
    17: {0.0: (0.536343, 0.624624, 0.748867), 0.03125: (0.0324462, 0.0656718, 0.0532821),
         2.0: (0.00317394, 0.000134823, 3.77269e-005)},
    25: {0.0: (0.530605, 0.613514, 0.739601), 0.0208333: (0.0211412, 0.0459286, 0.0378196),
         3.0: (0.000973794, 1.11862e-005, 9.43437e-007)},
}


@pytest.mark.parametrize("taps", sorted(PRESETS))
def test_kernel_reproduces_the_reference_preset_kernels(taps):
    p = params(strength=ssss.REFERENCE_STRENGTH, falloff=ssss.REFERENCE_FALLOFF)
    w = np.asarray(ssss.kernel_weights(p, "gaussians", taps), np.float64)
    off = ssss.tap_offsets(taps)
    for o, rgb in PRESETS[taps].items():
        i = int(np.argmin(np.abs(off - o)))
        assert abs(off[i] - o) < 1e-6
        np.testing.assert_allclose(w[i], rgb, rtol=2e-5, err_msg=f"offset {o}")
        np.testing.assert_allclose(w[taps - 1 - i], rgb, rtol=2e-5)  # mirrored


@pytest.mark.parametrize("taps", [5, 11, 17, 25])
def test_gaussians_kernel_matches_numpy_calculate_kernel(taps):
    rng = np.random.default_rng(taps)
    s, fo = rng.uniform(0.1, 0.9, 3), rng.uniform(0.05, 0.95, 3)
    off, want = np_calculate_kernel(taps, s, fo)
    np.testing.assert_allclose(ssss.tap_offsets(taps), off, atol=1e-12)
    got = np.asarray(ssss.kernel_weights(params(strength=s, falloff=fo), "gaussians", taps))
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(got.sum(0), 1.0, atol=1e-6)


@pytest.mark.parametrize("taps", [11, 25])
def test_burley_kernel_is_the_cell_mass_of_burleys_marginal(taps):
    """Each tap weighs the mass of Burley's 1D marginal P(x) = (K0(|x|/d) + K0(|x|/3d))/(4πd)
    over its cell (the exact profile by quadrature; the model uses its 5-Gaussian fit, whose
    radial CDF is within 0.5 %): the normalised weights agree to 3e-3."""
    from scipy.integrate import quad
    from scipy.special import k0

    d, width = np.array([0.8, 0.35, 0.2]), 5.0
    off = ssss.tap_offsets(taps)
    lo, hi = ssss.tap_cells(off)
    unit = width / 3.0
    marg = lambda x, dd: (k0(abs(x) / dd) + k0(abs(x) / (3 * dd))) / (4 * np.pi * dd)  # noqa: E731
    exact = np.array([[quad(marg, a * unit, b * unit, args=(dd,), points=[0.0] if a < 0 < b else None,
                            limit=200)[0] for dd in d] for a, b in zip(lo, hi, strict=True)])
    exact /= exact.sum(0)
    p = params("burley", strength=(1.0, 1.0, 1.0), d=d, width=width)
    got = np.asarray(ssss.kernel_weights(p, "burley", taps))
    np.testing.assert_allclose(got, exact, atol=3e-3)
    # cells tile [o_0, o_N-1] without gaps (the reference's trapezoid widths)
    np.testing.assert_allclose(hi - lo, ssss.tap_areas(off), atol=1e-12)


# ---------------------------------------------------------------------------------------------
# the blur
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("profile,taps,corr", [("gaussians", 11, 1.0), ("burley", 17, 2.5)])
def test_blur_matches_numpy_reference_on_a_random_gbuffer(profile, taps, corr):
    """A random frame, coverage and linear depth (steps of a few mm, a kernel of several pixels):
    the JAX passes equal the NumPy passes written from the formula (float precision)."""
    rng = np.random.default_rng(5)
    h, w = 10, 12
    mask = (rng.random((h, w)) < 0.8).astype(float)
    depth = rng.uniform(48.0, 54.0, (h, w)) * mask
    img = rng.uniform(0.0, 1.0, (h, w, 3)) * mask[..., None]
    p = params(profile, width=4.0)
    got, wt = blur(img, screen_of(mask, depth, 90.0), p, profile, taps, corr)
    want = np_ssss(img, depth, mask, 90.0, ssss.tap_offsets(taps), wt, 4.0, corr)
    np.testing.assert_allclose(got, want, atol=2e-6)
    assert np.abs(want - img).max() > 0.05  # it does blur


@pytest.mark.parametrize("profile", ["gaussians", "burley"])
def test_flat_depth_separable_blur_is_a_2d_convolution_with_the_outer_product(profile):
    """On a flat depth the two passes are one 2D convolution with K[m, n] = k[m]·k[n], k the
    pass's discrete 1D kernel: each tap at t = o·step spreads over pixels by linear
    interpolation, k[m] = Σ_k w_k max(0, 1 − |m − t_k|). Checked on the interior (the footprint
    inside the frame)."""
    rng = np.random.default_rng(1)
    n, z, focal, width, taps = 26, 50.0, 64.0, 4.0, 17
    step = width / 3.0 * focal / z  # 1.71 px per kernel unit: fractional taps
    img = rng.uniform(0.0, 1.0, (n, n, 3))
    mask, depth = np.ones((n, n)), np.full((n, n), z)
    p = params(profile, width=width)
    got, wt = blur(img, screen_of(mask, depth, focal), p, profile, taps, 1.0)
    t = ssss.tap_offsets(taps) * step
    reach = int(np.ceil(np.abs(t).max())) + 1
    m = np.arange(-reach, reach + 1)
    k = np.sum(wt[:, None, :] * np.maximum(0.0, 1.0 - np.abs(m[None, :, None] - t[:, None, None])), 0)
    np.testing.assert_allclose(k.sum(0), 1.0, atol=1e-6)
    k2 = k[:, None, :] * k[None, :, :]  # [M, M, 3] the separable kernel
    want = np.zeros_like(img)
    for r in range(reach, n - reach):
        for c in range(reach, n - reach):
            want[r, c] = np.sum(k2 * img[r - reach:r + reach + 1, c - reach:c + reach + 1], (0, 1))
    inner = (slice(reach, n - reach), slice(reach, n - reach))
    np.testing.assert_allclose(got[inner], want[inner], atol=2e-6)
    assert np.abs(got[inner] - img[inner]).max() > 0.05


def _planes(d_mm, n=24, focal=60.0, z=50.0):
    """Two planes facing the camera, the near one (columns < n/2, z) lit with 1, the far one
    (z + d_mm) dark."""
    depth = np.where(np.arange(n)[None, :] < n // 2, z, z + d_mm) * np.ones((n, 1))
    img = np.where(np.arange(n)[None, :, None] < n // 2, 1.0, 0.0) * np.ones((n, 1, 3))
    return img, depth, np.ones((n, n)), focal


@pytest.mark.parametrize("corr,d_mm", [(1.0, 5.0), (2.0, 2.0), (0.5, 30.0)])
def test_no_bleed_across_a_depth_edge_where_the_depth_step_rejects_every_tap(corr, d_mm):
    """correction · Δz ≥ sss_width: every near-plane texel a far-plane tap reads has s = 1 and
    contributes the (dark) centre colour exactly, so the far plane stays 0 (to float rounding)
    and the near plane is not darkened by the far one (it keeps its value 1)."""
    width, taps = 4.0, 17
    img, depth, mask, focal = _planes(d_mm)
    p = params(width=width)
    got, _ = blur(img, screen_of(mask, depth, focal), p, "gaussians", taps, corr)
    far, near = depth > depth.min(), depth == depth.min()
    assert corr * d_mm >= width
    assert np.abs(got[far]).max() <= 1e-7
    np.testing.assert_allclose(got[near], 1.0, atol=1e-6)
    # with the depth test off the same edge does bleed: the check can fail
    leak, _ = blur(img, screen_of(mask, depth, focal), p, "gaussians", taps, 0.0)
    assert leak[far].max() > 0.05


@pytest.mark.parametrize("corr", [0.25, 0.5])
def test_partial_depth_rejection_bleeds_no_more_than_the_reference(corr):
    """correction · Δz < sss_width: a far-plane tap keeps 1 − s = 1 − correction·Δz/width of a
    near texel, so the bleed is at most (1 − correction·Δz/width) · Σ_{o_k < 0} w_k per pass
    (derived bound); and never more than the reference's bilinear-then-test (NumPy), which lets
    the interpolated depth's smaller Δz through."""
    width, taps, d_mm = 4.0, 11, 2.0
    img, depth, mask, focal = _planes(d_mm, n=16)
    p = params(width=width)
    got, wt = blur(img, screen_of(mask, depth, focal), p, "gaussians", taps, corr)
    ref = np_ssss(img, depth, mask, focal, ssss.tap_offsets(taps), wt, width, corr,
                  reference_bilinear=True)
    far = depth > depth.min()
    keep = 1.0 - corr * d_mm / width
    bound = keep * wt[ssss.tap_offsets(taps) < 0].sum(0)
    assert np.all(got[far] <= bound[None, :] + 1e-6)
    assert np.all(got[far] <= ref[far] + 1e-6)
    assert (ref[far] - got[far]).max() > 1e-3  # the reference's filtered depth lets more through


def test_mask_aware_silhouette():
    """A uniformly lit disk stays uniform up to its silhouette (off-object taps count as the
    centre, never as black), off-object pixels stay 0 — with the depth test off, so only the
    mask keeps the background out."""
    s = F.sphere_screen(20, 20)
    mask = np.asarray(s.mask)
    img = mask[..., None] * np.ones(3)
    got, _ = blur(img, s, params(width=6.0), "gaussians", 17, 0.0)
    np.testing.assert_allclose(got[mask > 0], 1.0, atol=1e-6)
    assert np.all(got[mask == 0] == 0.0)


# ---------------------------------------------------------------------------------------------
# the model: the post stage in render_samples, jit/vmap, degenerate inputs
# ---------------------------------------------------------------------------------------------


def test_model_applies_the_post_stage_to_the_lit_diffuse():
    """image = blur(albedo/π · E · max(n·l, 0)) (the term's render, then its post stage)."""
    buf, li = F.sphere_case(16, 16)
    model = make_model("ssss", F.PRIOR, shadows=False, taps=11)
    p = model.init(F.PRIOR)
    img = np.asarray(jax.jit(model.__call__)(p, buf, li), np.float64)
    s = F.np_screen(buf)
    wi, e = F.np_incident(li.light, s["position"])
    lit = (s["mask"][..., None] * np.asarray(p["ssss"].albedo) / np.pi * e
           * np.maximum(np.sum(s["normal"] * wi, -1), 0.0)[..., None])
    wt = np.asarray(ssss.kernel_weights(p["ssss"], "gaussians", 11), np.float64)
    want = np_ssss(lit, np.asarray(buf.screen.depth, float), s["mask"], float(buf.screen.focal),
                   ssss.tap_offsets(11), wt, float(p["ssss"].width[0]), 1.0)
    np.testing.assert_allclose(img, want, rtol=1e-4, atol=1e-6 * want.max())


@pytest.mark.parametrize("profile", ["gaussians", "burley"])
def test_degenerate_inputs_are_finite(profile):
    """Zero width (outside the constraint: the identity), an empty mask, a depth discontinuity of
    10⁶ mm inside the footprint, zero linear depth on the object, grazing light: finite values
    and gradients."""
    n = 12
    img, depth, mask, focal = _planes(1e6, n=n)
    depth[3, 3] = 0.0
    offs = jnp.asarray(ssss.tap_offsets(11), jnp.float32)

    def loss(p, img, screen):
        w = ssss.kernel_weights(p, profile, 11)
        return jnp.sum(ssss.ssss_blur(img, screen, w, offs, p.width[0], 1.0) ** 2)

    g = jax.jit(jax.value_and_grad(loss))
    for name, p, im, scr in [
        ("edge", params(profile), img, screen_of(mask, depth, focal)),
        ("zero_width", params(profile, width=0.0), img, screen_of(mask, depth, focal)),
        ("empty_mask", params(profile), img * 0.0, screen_of(mask * 0.0, depth * 0.0, focal)),
    ]:
        val, grad = g(p, jnp.asarray(im, jnp.float32), scr)
        assert np.isfinite(float(val)), name
        assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(grad)), name
    same, _ = blur(img, screen_of(mask, depth, focal), params(profile, width=0.0), profile, 11, 1.0)
    np.testing.assert_allclose(same, img, atol=1e-6)  # zero width: the identity
    # grazing light on the analytic sphere: the lit diffuse → 0 at the terminator, still finite
    buf, li = F.sphere_case(12, 12, light=F.light_arrays("directional", direction=(1.0, 0.0, 0.0)))
    model = make_model("ssss", F.PRIOR, profile=profile, shadows=False)
    val, grad = jax.jit(jax.value_and_grad(lambda q: jnp.sum(model(q, buf, li))))(model.init(F.PRIOR))
    assert np.isfinite(float(val)) and all(np.all(np.isfinite(np.asarray(x)))
                                           for x in jax.tree.leaves(grad))


# ---------------------------------------------------------------------------------------------
# recovery
# ---------------------------------------------------------------------------------------------


def test_fit_recovers_strength_and_per_channel_widths_from_a_synthetic_target():
    """A target rendered by the model (analytic sphere, three narrow spot lights whose sharp
    edges the blur softens) is fitted back from the prior's start with L-BFGS (float64: the
    strength–width valley is long and flat): the strengths, the per-channel widths
    sss_width · (0.001 + falloff) (the reference's sss_width and falloff trade off: only their
    product shapes a channel) and the albedo come back."""
    n = 24
    model = make_model("ssss", F.PRIOR, shadows=False, taps=11)
    pos = [(-20.0, 10.0, 50.0), (5.0, 25.0, 50.0), (25.0, -15.0, 45.0)]
    lights = F.stack([F.random_light_input(np.random.default_rng(i), (n, n), light=F.light_arrays(
        "spot", position=q, direction=-np.asarray(q), cutoff_deg=7.0, beam_deg=5.0))
        for i, q in enumerate(pos)])
    start = model.init(F.PRIOR)
    truth = {"ssss": start["ssss"]._replace(strength=jnp.array([0.7, 0.5, 0.35]),
                                            falloff=jnp.array([0.9, 0.5, 0.3]), width=jnp.array([7.0]))}
    cons = model.constraints
    opt = optax.lbfgs()
    with jax.enable_x64(True):
        buf, lights, start, truth = F.to_f64((Buffers(screen=F.sphere_screen(n, n)), lights, start,
                                              truth))
        target = jax.jit(model.render_lights)(truth, buf, lights)

        def loss(u):
            img = model.render_lights(to_constrained(cons, u), buf, lights)
            return jnp.mean((img - target) ** 2) / jnp.mean(target**2)

        @jax.jit
        def run(u):
            def body(_, carry):
                u, st = carry
                val, grad = jax.value_and_grad(loss)(u)
                up, st = opt.update(grad, st, u, value=val, grad=grad, value_fn=loss)
                return optax.apply_updates(u, up), st

            return jax.lax.fori_loop(0, 250, body, (u, opt.init(u)))[0]

        u0 = to_unconstrained(cons, start)
        u = run(u0)
        got, want = to_constrained(cons, u)["ssss"], truth["ssss"]
        assert float(loss(u)) < 1e-5 * float(loss(u0))
    eff = lambda q: np.asarray(q.width)[0] * (0.001 + np.asarray(q.falloff))  # noqa: E731
    np.testing.assert_allclose(np.asarray(got.strength), np.asarray(want.strength), atol=0.02)
    np.testing.assert_allclose(eff(got), eff(want), rtol=0.05)
    np.testing.assert_allclose(np.asarray(got.albedo), np.asarray(want.albedo), rtol=0.01)
    # the start was far off: the test can fail
    assert np.abs(eff(start["ssss"]) - eff(want)).max() > 0.2 * eff(want).max()
