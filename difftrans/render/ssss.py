"""Separable screen-space subsurface scattering (Jimenez, Zsolnai, Jarabo, Freude, Auzinger, Wu,
von der Pahlen, Wimmer, Gutierrez 2015, "Separable Subsurface Scattering", CGF 34(6); the public
reference implementation iryoku/separable-sss ``SeparableSSS.h`` (``SSSSBlurPS``) and its kernel
builder ``Demo/Code/SeparableSSS.cpp`` (``calculateKernel``), the same construction as Unreal 4's
legacy ``ComputeMirroredSSSKernel``).

The term renders the **lit diffuse image** L = (albedo/π) · E · max(n·l, 0) · V (V: shadow-map
visibility when ``shadows``) and its screen-space ``post`` stage blurs the term's whole [Hk, Wk, 3]
frame with two 1D passes, horizontal then vertical, each

    out(p) = Σ_k w_k · tap_k(p),   tap_k = the frame at p + o_k · step(p) · dir,

with one kernel of N taps (``taps``, odd; the reference ships 11, 17 and 25):

* **placement** (``calculateKernel``): range R = 3 for N > 20, else 2; o_i = R·sign(t)·t²/R² for
  t evenly spaced over [−R, R] (taps dense near the centre), in kernel units;
* **weights**, per channel c, normalised to sum 1 over the taps:
  ``gaussians`` (the reference): w_i ∝ area_i · P(o_i / (0.001 + falloff_c)), area_i half the
  distance to the neighbouring taps, P(r) = Σ_j a_j exp(−r²/2v_j)/(2πv_j) the red channel of d'Eon's
  six-Gaussian skin fit (GPU Gems 3 ch. 14; table in ``/work/shared/references.md``) without its
  narrowest Gaussian (v = 0.0064 mm², "directly bounced light, accounted by the strength");
  ``burley``: Burley's normalised diffusion (Christensen & Burley 2015) with a per-channel shape d_c
  (mm): its radial profile is singular at r = 0, so a point sample (what the reference does with
  its Gaussians) is undefined; w_i is instead the mass of the profile's 1D marginal over the tap's
  cell [midpoints to the neighbours; the end cells stop at the end taps, like the reference's
  trapezoid], from the 5-Gaussian fit of :mod:`.separable` (radial CDF error 0.5 %), which makes
  the separable blur exact for a light pattern that varies along one axis (a straight terminator);
* **strength** (per channel, the share that is blurred): w_centre ← (1 − s) + s·w_centre,
  w_other ← s·w_other (both passes, as the reference: the sharp share after both is (1 − s)²);
* **step** (``SSSSBlurPS``): a tap at kernel offset o lands o·``sss_width``/3 mm away on a surface
  facing the camera ("divide by 3 as the kernels range from −3 to 3"), i.e.
  step = (sss_width / 3) · focal / z sub-pixels per kernel unit, z the centre's linear view depth
  and focal the focal length in sub-pixels (:class:`~.buffers.Screen`); the reference's sssWidth
  is half of ``sss_width`` (it measures the step in texture coordinates against the vertical field
  of view, whose span is 2 · tan(fov/2) · z);
* **follow surface** (``SSSS_FOLLOW_SURFACE``): a tap's colour is lerped towards the centre colour
  by s = saturate(``correction`` · |z_tap − z| / sss_width) (0 turns it off). The reference's
  constant (300 · distanceToProjectionWindow · sssWidth, in its scene units) is dimensional; this
  form is scale-free: a depth step of sss_width / correction rejects a tap completely;
* **mask-aware**: a tap texel off the object or off the frame counts as the centre colour (the
  reference's background sits at a far depth, so its follow-surface lerp does the same), and
  off-object pixels stay black.

Taps fall between pixels: each reads its two neighbouring texels (linear interpolation along the
pass), the follow-surface and mask test applied **per texel** before interpolating (the reference
filters first, then tests the interpolated depth: at a depth edge a bilinear fetch mixes both
sides and lets up to sss_width/(4 · correction · Δz) of the far side's colour through). The blur
is linear in the image, so a game runs it once on the sum of the lights' lit diffuse; the model
runs it per light (the shared contract), which is the same.

Parameters: ``gaussians``: albedo, strength, falloff (each [3] in (0, 1)), sss_width [1] (mm) —
sss_width and falloff trade off (only sss_width · (0.001 + falloff_c) shapes channel c);
``burley``: albedo, strength, d [3] (mm), sss_width [1] (mm: where the taps land).

Conventions: lengths mm; kernel offsets in kernel units (× sss_width/3 mm); E in W/mm²; images
[Hk, Wk, 3] radiance; the first (horizontal) pass runs along x (axis 1), the second along y.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import erf

from ..errors import FieldError
from .constraints import Positive, Unit
from .diffuse import ALBEDO, BIAS_OPTION, albedo_guess, shadows_option
from .model import SHADOW_BIAS, Prior, screen_visibility
from .numerics import safe_div
from .profiles import burley_d_from_variance, profile_settings, rounded
from .separable import BURLEY_GAUSS_SIGMAS, BURLEY_GAUSS_WEIGHTS
from .term import GLNeeds, GLPost, Nesting, Option, Param, Term, TermKind

__all__ = ["GaussiansSSSS", "BurleySSSS", "ssss_term", "tap_offsets", "tap_areas", "tap_cells",
           "kernel_weights", "step_map", "blur_pass", "ssss_blur", "deon_burley_d", "PROFILES",
           "DEON_VARIANCES", "DEON_RED", "REFERENCE_STRENGTH", "REFERENCE_FALLOFF", "SSSS"]

PROFILES = ("gaussians", "burley")
#: d'Eon & Luebke's skin fit (GPU Gems 3 ch. 14): variances (mm²) and the red channel's weights;
#: the separable profile leaves out the first (directly bounced light, the strength's share)
DEON_VARIANCES = (0.0064, 0.0484, 0.187, 0.567, 1.99, 7.41)
DEON_RED = (0.233, 0.100, 0.118, 0.113, 0.358, 0.078)
#: the reference's defaults (SeparableSSS.cpp constructor)
REFERENCE_STRENGTH = (0.48, 0.41, 0.28)
REFERENCE_FALLOFF = (1.0, 0.37, 0.3)
#: falloff floor of the reference's Gaussian: r / (0.001 + falloff)
FALLOFF_EPS = 0.001
#: linear view depth floor, mm (the step divides by it)
MIN_DEPTH = 1e-3
#: Burley's init: the outermost tap sits this many d_max from the centre
BURLEY_REACH = 8.0
#: the Burley d (mm) the kernel of a term nested from Lambert is shaped by (no prior there; at
#: zero strength it does not reach the image)
NEST_D = 1.0


class GaussiansSSSS(NamedTuple):
    albedo: jax.Array  # [3] diffuse albedo
    strength: jax.Array  # [3] share blurred per pass, (0, 1)
    falloff: jax.Array  # [3] per-channel narrowing of the profile, (0, 1)
    width: jax.Array  # [1] sss_width, mm


class BurleySSSS(NamedTuple):
    albedo: jax.Array  # [3]
    strength: jax.Array  # [3]
    d: jax.Array  # [3] Burley shape parameter per channel, mm
    width: jax.Array  # [1] sss_width, mm


# ---------------------------------------------------------------------------------------------
# the kernel (NumPy placement, JAX weights)
# ---------------------------------------------------------------------------------------------


def tap_offsets(taps: int) -> np.ndarray:
    """[N] kernel offsets, ascending, the centre (0) at index N // 2 (``calculateKernel``)."""
    rng = 3.0 if taps > 20 else 2.0
    t = -rng + np.arange(taps) * (2.0 * rng / (taps - 1))
    return rng * np.sign(t) * t**2 / rng**2


def tap_areas(offsets) -> np.ndarray:
    """[N] the trapezoid area of each tap: half the distance to each neighbour."""
    gap = np.abs(np.diff(np.asarray(offsets, np.float64)))
    return (np.concatenate([[0.0], gap]) + np.concatenate([gap, [0.0]])) / 2.0


def tap_cells(offsets) -> tuple[np.ndarray, np.ndarray]:
    """([N] lower, [N] upper) edges of each tap's cell: midpoints to the neighbours; the end
    cells stop at the end taps (the same widths as :func:`tap_areas`)."""
    o = np.asarray(offsets, np.float64)
    mid = 0.5 * (o[:-1] + o[1:])
    return np.concatenate([[o[0]], mid]), np.concatenate([mid, [o[-1]]])


def deon_burley_d() -> float:
    """Burley d (kernel units) with the mean squared radius of the separable d'Eon profile P(r)
    (E[r²] = 2·Σ a_j v_j / Σ a_j = 14 d²; ≈ 0.507): channel c's kernel, P(r / (0.001 + f_c)) at
    sss_width W, is then d_c = 0.507·(0.001 + f_c)·W/3 mm in the profile terms engines use."""
    a, v = np.asarray(DEON_RED[1:]), np.asarray(DEON_VARIANCES[1:])
    return float(burley_d_from_variance((a * v).sum() / a.sum()))


def _gaussians_profile(r, falloff):
    """[N, 3] the reference's separable profile at offsets r [N] (kernel units)."""
    a = jnp.asarray(DEON_RED[1:], r.dtype)
    v = jnp.asarray(DEON_VARIANCES[1:], r.dtype)
    rr = r[:, None] / (FALLOFF_EPS + falloff[None, :])  # [N, 3]
    g = jnp.exp(-(rr[..., None] ** 2) / (2.0 * v)) / (2.0 * jnp.pi * v)  # [N, 3, J]
    return jnp.sum(a * g, axis=-1)


def _burley_cells(lo, hi, d, unit):
    """[N, 3] mass of Burley's 1D marginal (its Gaussian fit) over cells [lo, hi] (kernel units,
    ``unit`` mm each), shape d [3] mm. erf differences keep tiny masses accurate (no 1 − 1)."""
    s = jnp.asarray(BURLEY_GAUSS_SIGMAS, d.dtype)
    a = jnp.asarray(BURLEY_GAUSS_WEIGHTS, d.dtype)
    sig = (s[:, None] * d[None, :]) * np.sqrt(2.0)  # [J, 3]
    up = erf(hi[:, None, None] * unit / sig)
    dn = erf(lo[:, None, None] * unit / sig)
    return jnp.sum(a[:, None] * 0.5 * (up - dn), axis=1)  # [N, 3]


def kernel_weights(params, profile: str, taps: int):
    """[N, 3] the tap weights per channel, in :func:`tap_offsets` order, strength applied."""
    dtype = params.strength.dtype
    off = tap_offsets(taps)
    if profile == "gaussians":
        w = jnp.asarray(tap_areas(off), dtype)[:, None] * _gaussians_profile(
            jnp.asarray(off, dtype), params.falloff)
    elif profile == "burley":
        lo, hi = tap_cells(off)
        w = _burley_cells(jnp.asarray(lo, dtype), jnp.asarray(hi, dtype), params.d,
                          params.width[0] / 3.0)
    else:
        raise FieldError("profile", f"use one of {', '.join(PROFILES)}, got {profile!r}.")
    centre = jnp.zeros((taps, 1), dtype).at[taps // 2].set(1.0)
    # the centre cell always has mass unless it underflows (Burley at sss_width 0: every tap
    # then sits on the centre pixel, so any normalised kernel is the identity)
    total = jnp.sum(w, axis=0, keepdims=True)
    w = jnp.where(total > 1e-30, safe_div(w, total, 1e-30), centre)
    s = params.strength[None, :]
    return s * w + (1.0 - s) * centre


# ---------------------------------------------------------------------------------------------
# the blur
# ---------------------------------------------------------------------------------------------


def step_map(screen, width):
    """[Hk, Wk] sub-pixels per kernel unit at each pixel: (sss_width/3) · focal / z."""
    if screen.depth is None or screen.focal is None:
        raise ValueError("screen.depth / screen.focal: the screen-space blur needs the camera's "
                         "linear depth and focal length; rebuild the screen pass (difftrans.passes).")
    on = screen.mask > 0
    z = jnp.where(on, jnp.maximum(screen.depth, MIN_DEPTH), 1.0)
    return width / 3.0 * screen.focal / z


def blur_pass(image, depth, mask, step, weights, offsets, width, correction: float):
    """One 1D pass along axis 1 (see the module docstring): image [H, W, 3], depth, mask and
    step [H, W], weights [N, 3], offsets [N] (kernel units), width (mm)."""
    h, w = mask.shape
    dtype = image.dtype
    x = (jnp.arange(w, dtype=dtype)[None, :, None]
         + jnp.asarray(offsets, dtype)[None, None, :] * step[..., None])  # [H, W, N]
    x = jnp.clip(x, -1.0, float(w))  # beyond: both texels off the frame (the centre colour)
    x0 = jnp.floor(x)
    f = (x - x0)[..., None]
    i0 = x0.astype(jnp.int32)
    rows = jnp.arange(h)[:, None, None]
    cm = image[:, :, None, :]
    zm = depth[:, :, None]

    def texel(i):
        inside = ((i >= 0) & (i < w)).astype(dtype)
        ic = jnp.clip(i, 0, w - 1)
        m = mask[rows, ic] * inside
        # width 0 (outside the constraint): every tap is the centre pixel, |dz| = 0
        s = jnp.clip(safe_div(correction * jnp.abs(depth[rows, ic] - zm), width), 0.0, 1.0)
        return cm + (m * (1.0 - s))[..., None] * (image[rows, ic] - cm)

    taps = (1.0 - f) * texel(i0) + f * texel(i0 + 1)
    return jnp.sum(weights * taps, axis=2) * mask[..., None]


def ssss_blur(image, screen, weights, offsets, width, correction: float, step=None):
    """The two passes, horizontal then vertical, over a [Hk, Wk, 3] frame."""
    step = step_map(screen, width) if step is None else step
    depth = jnp.where(screen.mask > 0, screen.depth, 0.0)
    mask = screen.mask
    out = blur_pass(image, depth, mask, step, weights, offsets, width, correction)
    t = lambda a: jnp.swapaxes(a, 0, 1)  # noqa: E731
    out = blur_pass(t(out), t(depth), t(mask), t(step), weights, offsets, width, correction)
    return t(out)


# ---------------------------------------------------------------------------------------------
# the term
# ---------------------------------------------------------------------------------------------


def _guess(prior: Prior, profile: str, taps: int):
    d = np.maximum(np.asarray(prior.burley_d, np.float64), 0.01)
    return _kernel_guess(albedo_guess(prior), jnp.asarray(REFERENCE_STRENGTH, jnp.float32), d,
                         profile, taps)


def _kernel_guess(albedo, strength, d, profile: str, taps: int):
    """The parameters of a kernel shaped like a Burley profile of shape d [3] (mm)."""
    if profile == "burley":
        rng = 3.0 if taps > 20 else 2.0
        width = 3.0 * BURLEY_REACH * d.max() / rng  # the outermost tap at BURLEY_REACH · d_max
        return BurleySSSS(albedo, strength, jnp.asarray(d, jnp.float32),
                          jnp.asarray([width], jnp.float32))
    # the d'Eon profile's Burley-equivalent d at falloff f and width W: d_eon·(0.001 + f)·W/3
    falloff = np.clip(d / d.max(), 0.05, 0.95)
    width = 3.0 * d.max() / (deon_burley_d() * (FALLOFF_EPS + falloff.max()))
    return GaussiansSSSS(albedo, strength, jnp.asarray(falloff, jnp.float32),
                         jnp.asarray([width], jnp.float32))


def ssss_term(profile: str = "gaussians", taps: int = 17, correction: float = 1.0,
              shadows: bool = True, bias: float = SHADOW_BIAS, name: str = "ssss") -> Term:
    """The separable screen-space SSS term (see the module docstring for the options)."""
    if profile not in PROFILES:
        raise FieldError("profile", f"use one of {', '.join(PROFILES)}, got {profile!r}.")
    if taps < 3 or taps % 2 == 0:
        raise FieldError("taps", f"need an odd number of taps >= 3 (the reference ships 11, 17, "
                         f"25), got {taps}.")
    strength = Param((3,), Unit(), "unitless", "share of the lit diffuse blurred per pass "
                     "(the reference's strength; Unreal's SubsurfaceColor)")
    width = Param((1,), Positive(floor=1e-3), "mm", "sss_width: a tap at kernel offset o lands "
                  "o*sss_width/3 mm away (twice the reference's sssWidth)")
    if profile == "gaussians":
        cons = GaussiansSSSS(ALBEDO, strength, Param((3,), Unit(), "unitless",
                                                     "per-channel falloff: the profile at r / "
                                                     "(0.001 + falloff) (Unreal's FalloffColor)"),
                             width)
    else:
        cons = BurleySSSS(ALBEDO, strength, Param((3,), Positive(floor=1e-3), "mm",
                                                  "Burley shape parameter d per channel"), width)
    offsets = tap_offsets(taps)

    def render(p, buffers, light, sh, aux=None):
        vis = screen_visibility(buffers, light, bias) if shadows else 1.0
        return sh.mask * (p.albedo / jnp.pi) * sh.irradiance * jnp.maximum(sh.n_dot_l, 0.0) * vis

    def prepare(p, buffers):
        return {"weights": kernel_weights(p, profile, taps),
                "step": step_map(buffers.screen, p.width[0])}

    def post(p, buffers, image, aux=None):
        aux = prepare(p, buffers) if aux is None else aux
        return ssss_blur(image, buffers.screen, aux["weights"], offsets, p.width[0], correction,
                         aux["step"])

    return Term(spec=SSSS, name=name, params=cons, init=lambda prior: _guess(prior, profile, taps),
                render=render, prepare=prepare, post=post,
                passes=frozenset({"shadow_map"} if shadows else set()),
                options={"profile": profile, "taps": taps, "correction": correction,
                         "shadows": shadows, "bias": bias},
                shadow_bias=bias if shadows else None)


# ---------------------------------------------------------------------------------------------
# export hooks: the lit diffuse term, the two blur passes with their kernel table, engine fields
# ---------------------------------------------------------------------------------------------


def kernel_table(term: Term, params) -> tuple[np.ndarray, np.ndarray]:
    """(offsets [N], weights [N, 3]) as the model computes them (float32), centre first — the
    reference's ``float4 kernel[]`` layout (rgb weights, a offset)."""
    o = term.options
    p = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), params)
    w = np.asarray(kernel_weights(p, o["profile"], o["taps"]), np.float64)
    off = np.asarray(tap_offsets(o["taps"]), np.float32).astype(np.float64)
    order = np.r_[o["taps"] // 2, np.arange(o["taps"] // 2), np.arange(o["taps"] // 2 + 1, o["taps"])]
    return off[order], w[order]


SSSS_PASSES = """\
$f3 dt_${T}_texel($i2 q, $f3 cm, float zm) {
    // one texel of a tap: off the frame or the object -> the centre colour; across a depth step
    // -> lerped towards it by saturate(correction |z - zm| / width) (follow surface)
    $i2 size = dt_${T}_color_size();
    float m = 0.0;
    float z = zm;
    $f3 c = cm;
    if (q.x >= 0 && q.y >= 0 && q.x < size.x && q.y < size.y) {
        $f4 dz = dt_${T}_depth_fetch(q);
        m = dz.g;
        z = dz.r;
        c = dt_${T}_color_fetch(q).rgb;
    }
    float s = $saturate(${C} * abs(z - zm) / ${W});
    return cm + (m * (1.0 - s)) * (c - cm);
}

$f3 dt_${T}_blur($i2 ij, $i2 dir) {
    // one 1D pass along dir: sum_k w_k lerp(texel(floor(x)), texel(floor(x) + 1), frac(x)),
    // x = pixel + o_k * step, step = (width / 3) * focal / depth sub-pixels per kernel unit
    $f4 dzm = dt_${T}_depth_fetch(ij);
    if (dzm.g <= 0.0) return $v3(0.0);
    $f3 cm = dt_${T}_color_fetch(ij).rgb;
    float zm = max(dzm.r, ${MIN_DEPTH});
    float step = ${W} / 3.0 * dt_${T}_focal_px / zm;
    $i2 size = dt_${T}_color_size();
    int p = dir.x != 0 ? ij.x : ij.y;
    float len = $float(dir.x != 0 ? size.x : size.y);
    $f3 acc = $v3(0.0);
    for (int k = 0; k < ${N}; ++k) {
        float x = clamp($float(p) + ${K}[k].a * step, -1.0, len);
        float x0 = floor(x);
        float f = x - x0;
        $i2 q = ij + dir * (int(x0) - p);
        acc += ${K}[k].rgb * ((1.0 - f) * dt_${T}_texel(q, cm, zm) + f * dt_${T}_texel(q + dir, cm, zm));
    }
    return acc;
}

$f3 dt_${T}_blur_h($i2 ij) { return dt_${T}_blur(ij, $i2(1, 0)); }

$f3 dt_${T}_blur_v($i2 ij) { return dt_${T}_blur(ij, $i2(0, 1)); }
"""


def _shader(b, t, p):
    o = t.options
    T = t.name
    U = lambda f: b.upper(T, f)  # noqa: E731
    b.vec(T, "albedo", "diffuse albedo, linear RGB (0..1)")
    b.const("float", U("bias"), o["bias"], "shadow-map depth bias, mm")
    b.const("float", U("width"), float(np.asarray(p.width).reshape(-1)[0]),
            "sss_width, mm: a tap at kernel offset o lands o * width / 3 mm away")
    b.const("float", U("correction"), o["correction"],
            "follow surface: saturate(correction |dz| / width) of a tap is the centre's (0: off)")
    vis = b.visibility(o["shadows"], U("bias"))
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // separable SSS: the lit diffuse (albedo / pi) E max(n.l, 0) V. Not part of dt_shade: draw
    // it into its own float target (sum the lights), blur with dt_${T}_blur_h then _v, add.
    float nl = dot(s.normal, inc.wi);
    return ${A} / DT_PI * inc.irradiance * (max(nl, 0.0) * $vis);
}
""", T=T, A=U("albedo"), vis=vis))
    off, w = kernel_table(t, p)
    lines = [f"// ---- separable SSS passes ({o['profile']} profile, {o['taps']} taps; Jimenez et al. "
             "2015, SeparableSSS.h) ----",
             b.d.const_array(U("kernel"), np.concatenate([w, off[:, None]], 1),
                             "taps: rgb = weight per channel (strength applied), a = offset in kernel "
                             "units; centre first (SeparableSSS.h's kernel[] layout)"),
             b.uniform("float", f"dt_{T}_focal_px", "focal length of the blurred target in pixels: "
                       "(width / 2) / tan(horizontal fov / 2)"),
             b.texture(f"{T}_color", "the pass's input: the lit diffuse target (dt_term_" + T
                       + "), then the horizontal pass's output (float RGB)",
                       {"what": f"dt_term_{T} target for dt_{T}_blur_h, its output for dt_{T}_blur_v",
                        "filter": "any (texelFetch)"}, inline=True),
             b.texture(f"{T}_depth", "r = linear view depth along the camera axis, mm; g = 1 on "
                       "the object (the SSS stencil), 0 elsewhere (float RG)",
                       {"what": "linear view depth (mm) and object coverage", "filter": "any (texelFetch)"},
                       inline=True),
             b.r(SSSS_PASSES, T=T, W=U("width"), C=U("correction"), K=U("kernel"), N=str(o["taps"]),
                 MIN_DEPTH=f"{MIN_DEPTH:.1e}")]
    b.code.append("\n".join(lines))
    b.entry(f"dt_term_{T}", "DtSurface, DtLight, DtIncident -> this term's lit diffuse (its own target)")
    b.entry(f"dt_{T}_blur_h", "pixel -> horizontal pass of the lit diffuse target")
    b.entry(f"dt_{T}_blur_v", "pixel -> vertical pass of the horizontal pass's output (add to the frame)")
    b.notes.append(f"{T}: separable screen-space SSS runs after lighting: dt_shade leaves it out. "
                   f"Per frame draw dt_term_{T} (summed over lights) into a float target, run "
                   f"dt_{T}_blur_h into a second target (dt_{T}_color = the first), then "
                   f"dt_{T}_blur_v (dt_{T}_color = the second) and add the result to dt_shade's.")


def _effective_d(t, p) -> np.ndarray:
    """Per-channel Burley d (mm) of the fitted kernel (gaussians: moment-matched)."""
    if t.options["profile"] == "burley":
        return np.asarray(p.d, np.float64)
    w = float(np.asarray(p.width).reshape(-1)[0])
    return deon_burley_d() * (FALLOFF_EPS + np.asarray(p.falloff, np.float64)) * w / 3.0


def _engine(t, p):
    o = t.options
    w = float(np.asarray(p.width).reshape(-1)[0])
    s = np.asarray(p.strength, np.float64)
    off, kern = kernel_table(t, p)
    gauss = o["profile"] == "gaussians"
    if gauss:
        falloff, f_exact = np.asarray(p.falloff, np.float64), True
    else:  # the d'Eon profile whose moment-matched d equals the fitted one
        falloff = np.clip(3.0 * np.asarray(p.d, np.float64) / (deon_burley_d() * w) - FALLOFF_EPS,
                          0.0, 1.0)
        f_exact = False
    ref = {
        "sssWidth": w / 2.0, "sssWidth_exact": True,
        "sssWidth_note": "world units = mm; the reference steps sssWidth * (1/tan(fovy/2)) / depth / 3 "
                         "in texture coordinates on both axes, so on a non-square frame its horizontal "
                         "footprint is aspect-ratio times ours (set SSSS_FOVY to the camera's vertical fov)",
        "strength": rounded(s), "strength_exact": True,
        "falloff": rounded(falloff), "falloff_exact": f_exact,
        "falloff_note": "exact: the same profile" if gauss else
                        "approximate: the Gaussian profile with the fitted Burley d's mean squared "
                        "radius; use 'kernel' (exact) instead",
        "n_samples": o["taps"], "kernel": rounded(np.concatenate([kern, off[:, None]], 1)),
        "kernel_exact": True,
        "kernel_note": "SSSS_N_SAMPLES custom kernel (float4: rgb weight, a offset), strength applied",
        "follow_surface": o["correction"] > 0,
        "follow_surface_note": (
            f"SSSS_FOLLOW_SURFACE 1; the reference lerps by saturate(300 * "
            f"distanceToProjectionWindow * sssWidth * |dz|) after a bilinear fetch, here by "
            f"saturate({o['correction']:g} * |dz| / {w:.6g} mm) per texel: replace 300 by "
            f"{o['correction']:g} / (distanceToProjectionWindow * sssWidth * {w:.6g}) in scene "
            "units (approximate at depth edges: the bilinear fetch lets more through)"
            if o["correction"] > 0 else
            "SSSS_FOLLOW_SURFACE 0 (no depth test; off-object taps still count as the centre, "
            "which the reference gets from its stencil and far background depth)"),
        "exact": gauss,
    }
    unreal = {
        "SubsurfaceColor": rounded(s), "SubsurfaceColor_exact": True,
        "FalloffColor": rounded(falloff), "FalloffColor_exact": f_exact and bool(np.all(falloff >= 0.009)),
        "ScatterRadius_cm": w / 10.0, "ScatterRadius_exact": False,
        "note": "Unreal's legacy separable Subsurface Profile builds this kernel "
                "(ComputeMirroredSSSKernel: SubsurfaceColor = strength, FalloffColor = falloff, "
                "clamped >= 0.009; 25/17/11 taps by quality); ScatterRadius (cm) is the world scale "
                "of the +-3 kernel, which Unreal turns into a step with its own projection "
                "constants: approximate, match the footprint visually",
    }
    d = _effective_d(t, p)
    prof = profile_settings(d, p.albedo, not gauss,
                            "fitted Burley d" if not gauss else
                            "moment-matched to the fitted d'Eon profile (E[r^2] = 14 d^2)",
                            mix=(1.0 - s) ** 2)
    prof["note"] = ("HDRP and Unreal's Burley profiles sample a 2D disk, not two 1D passes: "
                    "approximate; Tint = 1 - the sharp share (1 - strength)^2 after both passes")
    eng = {"separable_sss": ref, "unreal_separable_profile": unreal, "subsurface_profile": prof}
    missing = [f"{t.name}: the follow-surface correction ({o['correction']:g}) has no HDRP or Unreal "
               "Burley field; Unreal's separable path has its own fixed depth test"]
    return eng, missing


def _gl(t) -> GLNeeds:
    T = t.name
    return GLNeeds(shadow_ties=t.options["shadows"],
                   screen_post=GLPost(entries=(f"dt_{T}_blur_h", f"dt_{T}_blur_v"),
                                      input=f"dt_{T}_color", depth=f"dt_{T}_depth",
                                      focal=f"dt_{T}_focal_px"))


def _from_lambert(term: Term, parent: Term, p) -> GaussiansSSSS | BurleySSSS:
    """Zero strength: every tap weight becomes the centre's (the blur is the identity, the centre
    tap sits on the pixel itself), so the term is its lit diffuse image, Lambert's (same albedo,
    same shadow); the kernel is shaped by a Burley d of :data:`NEST_D` for the fit to grow."""
    o = term.options
    return _kernel_guess(jnp.asarray(p.albedo, jnp.float32), jnp.zeros(3, jnp.float32),
                         np.full(3, NEST_D), o["profile"], o["taps"])


SSSS = TermKind(
    name="ssss", summary="separable screen-space SSS: the lit diffuse blurred by two 1D passes",
    source="Jimenez et al. 2015, Separable Subsurface Scattering (CGF); SeparableSSS.h",
    options=(
        Option("profile", "gaussians", "str", choices=PROFILES, help="diffusion profile of the kernel"),
        Option("taps", 17, "int", lo=3, hi=63, help="taps per pass (odd; the reference: 11, 17, 25)"),
        Option("correction", 1.0, "float", lo=0.0, hi=1e3,
               help="follow surface: a depth step of width/correction rejects a tap (0: off)"),
        shadows_option(), BIAS_OPTION,
    ),
    build=ssss_term, shader=_shader, engine=_engine, gl=_gl,
    nest={"lambert": Nesting(_from_lambert)})
