"""Diffusion profiles in the terms engines take them, and the engine-setting blocks of
``engine.json`` (shared by every term kind's ``engine`` hook).

Profiles (Christensen & Burley 2015, "Approximate Reflectance Profiles for Efficient Subsurface
Scattering"; d'Eon & Luebke, GPU Gems 3 ch. 14):

* Burley's shape parameter d per channel is Unity HDRP's Diffusion Profile *scattering distance*
  (its Burley shape s = 1/d; profile distances in mm; ``DiffusionProfileSettings.cs``) — exact;
  Unreal's Subsurface Profile (Burley, "Enable Mean Free Path") and Substrate's slab (SSS MFP)
  take the mean free path ℓ = d·s(A) with the searchlight scaling s(A) = 1.85 − A + 7|A − 0.8|³
  of the surface albedo A (the paper's perpendicular-incidence fit) — exact up to the engine using
  the same scaling; ℓ is given in mm and cm (Unreal units). :func:`burley_mfp`,
  :func:`burley_d_from_mfp`, :func:`substrate_sss_mfp_cm`.
* Gaussian kernels: the Burley d with the same mean squared radius (a 2D Gaussian of variance v
  has E[r²] = 2v, Burley 14 d²), so d_c = √(Σ_j w_jc v_j / 7) — approximate; the error is the
  largest difference of the two radial CDFs (the share of the energy within r, a
  Kolmogorov–Smirnov distance): :func:`moment_matched_burley`, :func:`burley_cdf`,
  :func:`gaussians_cdf`.
* Unreal's legacy separable profile builds its kernel as the Separable SSS reference does
  (``SeparableSSS.cpp`` ``calculateKernel``; Unreal's ``ComputeMirroredSSSKernel`` follows it):
  d'Eon's skin Gaussians without the narrowest one (strength stands for it), each of variance
  v_i·((0.001 + falloff_c)·ScatterRadius/3)² per channel. :func:`separable_fit` moment-matches
  FalloffColor and ScatterRadius to a fitted kernel and states the CDF mismatch.
* A sharp mix m (share of the unblurred image): Unreal's per-channel *Tint* = 1 − m (the docs: "a
  per-channel mix factor between the original image and the SSS-filtered image").
* Transmission curves T(t) through a thickness t: :func:`exponential_fit` (log-linear, log-RMS
  error), :func:`burley_transmission` / :func:`burley_transmission_fit` ((A/4)(e^(−t/d) +
  3e^(−t/3d))), :func:`godot_transmittance_fit` (Godot 4's c·exp(−(8.25 t/depth)²),
  ``scene_forward_lights_inc.glsl`` ``light_compute``), :func:`godot_transmittance_from_burley`.
* Wrap lighting: :func:`wrap_fit` fits an engine's energy-conserving wrap with one scalar wrap
  (Godot's DIFFUSE_LAMBERT_WRAP with w = roughness; Filament's cloth ``Fd_Wrap(n·l, 0.5)``).

Engine blocks (the layout of ``engine.json``'s ``engines`` section, see
:mod:`difftrans.export.engine`): :data:`ENGINES` names each engine's setting set; a block is
:func:`engine_block` of named :func:`field` records, each ``{"value", "exact", "unit"?,
"error"?, "note"?, "divide_by"?}``: every approximate field carries its ``error`` (an
:func:`error` record ``{"metric", "value"}`` or the reason it cannot be computed). ``divide_by``
names another field of the same engine (e.g. ``albedo_color``) that the engine multiplies this
one by: the value given is the product, the assembled material divides; ``overridable`` marks
a default (Lambert's "no profile") that another term of the model may replace.
:func:`opaque_blocks` (a plain diffuse material in every engine), :func:`reflectance_profile_blocks`
/ :func:`kernel_profile_blocks` (a diffusion profile in every engine that has one) and
:func:`gltf_block` (the glTF export's physical inputs) are the common sets. A term kind's
``engine`` hook returns them under ``entries["engines"]`` as ``{engine id: block or the reason
it does not map}``.

Conventions: NumPy, float64; lengths mm unless a key says otherwise (``_cm``, ``_m``); colours
linear RGB; per-channel arrays [3]; curves [T, 3].
"""

from __future__ import annotations

import numpy as np

from ..errors import FieldError

__all__ = ["searchlight_scale", "burley_d_from_variance", "profile_settings", "kernel_profile",
           "rounded",
           # units
           "MM_PER_CM", "MM_PER_M", "mm_to_cm", "cm_to_mm", "mm_to_m", "m_to_mm",
           # profiles
           "burley_mfp", "burley_d_from_mfp", "substrate_sss_mfp_cm", "burley_cdf", "gaussians_cdf",
           "cdf_distance", "moment_matched_burley", "kernel_burley_d",
           "SEPARABLE_VARIANCES", "SEPARABLE_WEIGHTS", "FALLOFF_FLOOR", "separable_fit",
           "separable_strength",
           # curves
           "exponential_fit", "burley_transmission", "burley_transmission_fit",
           "godot_transmittance_fit", "godot_transmittance_from_burley", "GODOT_DEPTH_SCALE",
           "wrap_curve", "wrap_fit",
           # blocks
           "ENGINES", "field", "error", "engine_block", "opaque_blocks",
           "reflectance_profile_blocks", "kernel_profile_blocks", "gltf_block", "HDRP_WORLD_SCALE", "UNREAL_WORLD_UNIT_SCALE",
           "HDRP_TRANSMISSION_WRAP"]

MM_PER_CM = 10.0
MM_PER_M = 1000.0
#: HDRP Diffusion Profile World Scale (metres per unit) for a scene kept in difftrans's mm
HDRP_WORLD_SCALE = 0.001
#: the engine default of the Subsurface Profile's World Unit Scale (``FSubsurfaceProfileStruct``)
UNREAL_WORLD_UNIT_SCALE = 0.1
#: HDRP's TRANSMISSION_WRAP_LIGHT = cos(π/2 − π/12): the back-side wrap of its transmission
HDRP_TRANSMISSION_WRAP = float(np.cos(np.pi / 2 - np.pi / 12))
#: Godot 4's transmittance Gaussian: exp(−(GODOT_DEPTH_SCALE · z / depth)²)
GODOT_DEPTH_SCALE = 8.25
#: SeparableSSS.cpp ``profile()``: d'Eon's skin variances (mm²) and red weights without the
#: 0.0064 mm² lobe, which the reference leaves to ``strength`` (the unblurred share)
SEPARABLE_VARIANCES = (0.0484, 0.187, 0.567, 1.99, 7.41)
SEPARABLE_WEIGHTS = (0.100, 0.118, 0.113, 0.358, 0.078)
#: SeparableSSS.cpp ``gaussian()``: the profile is evaluated at r / (0.001 + falloff)
FALLOFF_FLOOR = 0.001


def rounded(x) -> list:
    """A JSON-ready list rounded to 9 decimals."""
    return np.round(np.asarray(x, np.float64), 9).tolist()


# ---------------------------------------------------------------------------------------------
# units
# ---------------------------------------------------------------------------------------------


def mm_to_cm(x):
    """mm → cm (Unreal's world unit)."""
    return np.asarray(x, np.float64) / MM_PER_CM


def cm_to_mm(x):
    return np.asarray(x, np.float64) * MM_PER_CM


def mm_to_m(x):
    """mm → m (glTF, Godot's and HDRP's world unit by default)."""
    return np.asarray(x, np.float64) / MM_PER_M


def m_to_mm(x):
    return np.asarray(x, np.float64) * MM_PER_M


# ---------------------------------------------------------------------------------------------
# diffusion profiles
# ---------------------------------------------------------------------------------------------


def searchlight_scale(albedo) -> np.ndarray:
    """Christensen–Burley searchlight scaling s(A) = 1.85 − A + 7|A − 0.8|³ (d = ℓ / s)."""
    a = np.clip(np.asarray(albedo, np.float64), 0.0, 1.0)
    return 1.85 - a + 7.0 * np.abs(a - 0.8) ** 3


def burley_mfp(d, albedo) -> np.ndarray:
    """The mean free path ℓ = d·s(A) (mm) of a Burley d (mm) at surface albedo A."""
    return np.asarray(d, np.float64) * searchlight_scale(albedo)


def burley_d_from_mfp(mfp, albedo) -> np.ndarray:
    """The Burley d = ℓ / s(A) (mm) of a mean free path ℓ (mm)."""
    return np.asarray(mfp, np.float64) / searchlight_scale(albedo)


def substrate_sss_mfp_cm(d, albedo) -> np.ndarray:
    """Unreal Substrate slab SSS MFP (cm, per channel) of a Burley d (mm) at albedo A."""
    return mm_to_cm(burley_mfp(d, albedo))


def burley_d_from_variance(v) -> np.ndarray:
    """The Burley d with the same mean squared radius as a 2D Gaussian mixture of variance v."""
    return np.sqrt(np.maximum(np.asarray(v, np.float64), 0.0) / 7.0)


def burley_cdf(r, d) -> np.ndarray:
    """[R, 3] the share of a Burley profile's energy within radius r [R] (d [3], mm)."""
    r = np.asarray(r, np.float64)[:, None]
    d = np.maximum(np.asarray(d, np.float64), 1e-30)[None]
    return 1.0 - 0.25 * np.exp(-r / d) - 0.75 * np.exp(-r / (3.0 * d))


def gaussians_cdf(r, variances, weights) -> np.ndarray:
    """[R, 3] the share within radius r of a 2D mixture Σ w_jc G(v_jc): variances [N] or [N, 3]
    (mm²), weights [N, 3] (normalised per channel here)."""
    r = np.asarray(r, np.float64)[:, None, None]
    v = np.asarray(variances, np.float64)
    v = v[:, None] if v.ndim == 1 else v
    w = np.asarray(weights, np.float64)
    w = w / np.maximum(w.sum(0, keepdims=True), 1e-30)
    return np.sum(w[None] * (1.0 - np.exp(-(r**2) / (2.0 * np.maximum(v[None], 1e-30)))), axis=1)


def cdf_distance(cdf_a, cdf_b) -> np.ndarray:
    """[3] the largest |difference| of two radial CDFs [R, 3] sampled at the same radii."""
    return np.abs(np.asarray(cdf_a) - np.asarray(cdf_b)).max(0)


def _radii(*scales) -> np.ndarray:
    """Radii that resolve every profile of these widths (mm): 0 … 60 × the widest, fine near 0."""
    s = [float(np.max(x)) for x in scales if np.size(x)]
    hi, lo = 60.0 * max(max(s), 1e-9), max(min(s), 1e-9)
    return np.unique(np.concatenate([np.linspace(0.0, hi, 8001), np.geomspace(lo * 1e-3, hi, 2001)]))


def moment_matched_burley(variances, weights) -> tuple[np.ndarray, np.ndarray]:
    """(d [3] mm, radial-CDF distance [3]) of the Burley profile with the mean squared radius of a
    Gaussian mixture (variances [N] mm², weights [N, 3])."""
    v = np.asarray(variances, np.float64)
    w = np.asarray(weights, np.float64)
    w = w / np.maximum(w.sum(0, keepdims=True), 1e-30)
    vv = v[:, None] if v.ndim == 1 else v
    d = burley_d_from_variance((w * vv).sum(0))
    r = _radii(d, np.sqrt(vv))
    return d, cdf_distance(burley_cdf(r, d), gaussians_cdf(r, v, w))


def kernel_burley_d(kernel: str, p) -> tuple[np.ndarray, bool, np.ndarray, str]:
    """(d [3] mm, exact, radial-CDF distance [3], how) of a fitted kernel: ``burley`` (field d),
    ``gauss`` (sigma) or ``gaussians`` (variances, weights)."""
    if kernel == "burley":
        return np.asarray(p.d, np.float64), True, np.zeros(3), "fitted Burley d"
    if kernel == "gauss":
        s = np.asarray(p.sigma, np.float64)
        d, ks = moment_matched_burley(s[None] ** 2, np.ones((1, 3)))
        return d, False, ks, "moment-matched to the fitted per-channel Gaussian (E[r^2] = 2 sigma^2 = 14 d^2)"
    if kernel == "gaussians":
        d, ks = moment_matched_burley(p.variances, p.weights)
        return d, False, ks, "moment-matched to the fitted sum of Gaussians (sum_j w_jc v_j = 7 d_c^2)"
    raise FieldError("kernel", f"no profile mapping for {kernel!r}; use burley, gauss or gaussians.")


def _kernel_cdf(kernel: str, p, r) -> np.ndarray:
    if kernel == "burley":
        return burley_cdf(r, p.d)
    if kernel == "gauss":
        return gaussians_cdf(r, np.asarray(p.sigma, np.float64)[None] ** 2, np.ones((1, 3)))
    return gaussians_cdf(r, p.variances, p.weights)


def _kernel_r2(kernel: str, p) -> np.ndarray:
    """[3] the mean squared radius E[r²] (mm²) of a fitted kernel."""
    if kernel == "burley":
        return 14.0 * np.asarray(p.d, np.float64) ** 2
    if kernel == "gauss":
        return 2.0 * np.asarray(p.sigma, np.float64) ** 2
    w = np.asarray(p.weights, np.float64)
    w = w / np.maximum(w.sum(0, keepdims=True), 1e-30)
    return 2.0 * (w * np.asarray(p.variances, np.float64)[:, None]).sum(0)


def separable_fit(r2, target_cdf=None) -> dict:
    """Unreal's legacy separable FalloffColor and ScatterRadius with a kernel of mean squared
    radius ``r2`` [3] (mm²): channel c's Gaussians get variances v_i·s_c², s_c = (0.001 + f_c)·W/3,
    so 2·v̄·s_c² = r2_c (v̄ the weight-averaged variance); W puts the widest channel at f = 1.

    Returns:
        ``falloff`` [3], ``scatter_radius_mm`` W, and, with ``target_cdf(r) -> [R, 3]``, the
        radial-CDF distance ``cdf_error`` [3] between that kernel and the target.
    """
    r2 = np.maximum(np.asarray(r2, np.float64), 1e-30)
    v = np.asarray(SEPARABLE_VARIANCES)
    w = np.asarray(SEPARABLE_WEIGHTS) / np.sum(SEPARABLE_WEIGHTS)
    s = np.sqrt(r2 / (2.0 * float(w @ v)))
    width = 3.0 * float(s.max()) / (1.0 + FALLOFF_FLOOR)
    falloff = 3.0 * s / width - FALLOFF_FLOOR
    out = {"falloff": falloff, "scatter_radius_mm": width}
    if target_cdf is not None:
        r = _radii(np.sqrt(r2))
        mix = gaussians_cdf(r, v[:, None] * s[None] ** 2, np.repeat(w[:, None], 3, 1))
        out["cdf_error"] = cdf_distance(mix, target_cdf(r))
    return out


def separable_strength(mix) -> tuple[np.ndarray, np.ndarray]:
    """(strength [3], cross-term weight [3]) of a sharp share ``mix`` after both separable passes:
    each pass keeps 1 − strength unblurred, so (1 − s)² = m; the passes also leave 2·s·(1 − s) of
    the light blurred along one axis only, which the fitted 2D mix has none of."""
    m = np.clip(np.asarray(mix, np.float64), 0.0, 1.0)
    s = 1.0 - np.sqrt(m)
    return s, 2.0 * s * (1.0 - s)


# ---------------------------------------------------------------------------------------------
# transmission curves and wrap functions
# ---------------------------------------------------------------------------------------------


def exponential_fit(x, y, floor: float = 1e-6) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(amplitude [3], extinction σ [3] 1/mm, log-RMS error [3]) of the log-linear least-squares
    fit A·exp(−σ x) to a curve y [K, 3] at x [K] (mm); samples below ``floor`` are ignored (a
    channel with fewer than two left gets σ = NaN and amplitude y[0])."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    amp, sig, rms = np.full(3, np.nan), np.full(3, np.nan), np.full(3, np.nan)
    for c in range(y.shape[1]):
        ok = y[:, c] > floor
        if ok.sum() >= 2:
            k, b0 = np.polyfit(x[ok], np.log(y[ok, c]), 1)
            sig[c], amp[c] = -k, np.exp(b0)
            rms[c] = np.sqrt(np.mean((np.log(y[ok, c]) - (k * x[ok] + b0)) ** 2))
        else:
            amp[c] = y[0, c]
    return amp, sig, rms


def burley_transmission(t, amplitude, d) -> np.ndarray:
    """[T, 3] the Burley transmission (A/4)(e^(−t/d) + 3e^(−t/3d)) at thicknesses t [T] (mm)."""
    t = np.asarray(t, np.float64)[:, None]
    d = np.maximum(np.asarray(d, np.float64), 1e-30)[None]
    return 0.25 * np.asarray(amplitude, np.float64) * (np.exp(-t / d) + 3.0 * np.exp(-t / (3.0 * d)))


def _rel_max(diff, curve) -> np.ndarray:
    return np.abs(diff).max(0) / np.maximum(np.abs(curve).max(0), 1e-30)


def burley_transmission_fit(t, curve) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A [3], d [3] mm, max relative error [3]) of the least-squares Burley transmission fit to
    a curve [T, 3] at thicknesses t [T] (mm): per channel, d over a fine log grid with A in closed
    form; error = max |difference| / max T."""
    t = np.asarray(t, np.float64)
    curve = np.asarray(curve, np.float64)
    span = max(float(t.max()), 1e-6)
    ds = np.geomspace(span * 1e-4, span * 1e3, 1401)
    basis = 0.25 * (np.exp(-t[None] / ds[:, None]) + 3.0 * np.exp(-t[None] / (3.0 * ds[:, None])))
    a_all = basis @ curve / np.maximum((basis**2).sum(1, keepdims=True), 1e-300)  # [D, 3]
    res = ((a_all[:, None, :] * basis[:, :, None] - curve[None]) ** 2).sum(1)  # [D, 3]
    d, a = np.empty(3), np.empty(3)
    for c, i in enumerate(res.argmin(0)):
        # refine between the grid neighbours (golden section on the log of d)
        lo, hi = np.log(ds[max(i - 1, 0)]), np.log(ds[min(i + 1, len(ds) - 1)])
        for _ in range(60):
            m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
            if _burley_residual(t, curve[:, c], np.exp(m1))[1] < _burley_residual(t, curve[:, c], np.exp(m2))[1]:
                hi = m2
            else:
                lo = m1
        d[c] = np.exp(0.5 * (lo + hi))
        a[c] = _burley_residual(t, curve[:, c], d[c])[0]
    return a, d, _rel_max(burley_transmission(t, a, d) - curve, curve)


def _burley_residual(t, y, d) -> tuple[float, float]:
    """(best A, squared residual) of (A/4)(e^(−t/d) + 3e^(−t/3d)) against y at one d."""
    b = 0.25 * (np.exp(-t / d) + 3.0 * np.exp(-t / (3.0 * d)))
    a = float(b @ y) / max(float(b @ b), 1e-300)
    return a, float(((a * b - y) ** 2).sum())


def godot_transmittance_fit(t, curve) -> dict:
    """Godot 4's transmittance c_c·exp(−(8.25 t / depth)²) least-squares fitted to a curve [T, 3]
    (t [T] mm): one depth (mm, log-grid search) for all channels, c per channel in closed form;
    each channel's residual is relative to its maximum, so every channel counts alike.

    Returns:
        ``depth_mm``, ``color`` [3] (c, the value × albedo Godot applies; ≥ 0) and
        ``max_rel_error`` [3] (max |difference| / max T per channel).
    """
    t = np.asarray(t, np.float64)
    curve = np.asarray(curve, np.float64)
    span = max(float(t.max()), 1e-6)
    scale = np.maximum(np.abs(curve).max(0), 1e-30)

    def fit(depth):
        g = np.exp(-(GODOT_DEPTH_SCALE * t / depth) ** 2)
        c = np.maximum(g @ curve / max(float(g @ g), 1e-300), 0.0)
        return c, float((((np.outer(g, c) - curve) / scale) ** 2).sum())

    logs = np.log(np.geomspace(span * 1e-2, span * 1e3, 1201))
    i = int(np.argmin([fit(np.exp(x))[1] for x in logs]))
    lo, hi = logs[max(i - 1, 0)], logs[min(i + 1, len(logs) - 1)]
    for _ in range(60):  # golden section between the grid neighbours
        m1, m2 = lo + 0.382 * (hi - lo), lo + 0.618 * (hi - lo)
        if fit(np.exp(m1))[1] < fit(np.exp(m2))[1]:
            hi = m2
        else:
            lo = m1
    depth = float(np.exp(0.5 * (lo + hi)))
    c = fit(depth)[0]
    g = np.exp(-(GODOT_DEPTH_SCALE * t / depth) ** 2)
    return {"depth_mm": depth, "color": c, "max_rel_error": _rel_max(np.outer(g, c) - curve, curve)}


def godot_transmittance_from_burley(amplitude, d, t_max=None) -> dict:
    """:func:`godot_transmittance_fit` of the Burley transmission (A [3], d [3] mm) over
    0 … t_max (default 6 × the largest d, where the slowest channel is down to ~10 %)."""
    d = np.asarray(d, np.float64)
    t = np.linspace(0.0, float(t_max) if t_max else 6.0 * float(d.max()), 257)
    return godot_transmittance_fit(t, burley_transmission(t, amplitude, d))


def wrap_curve(n_dot_l, w, variant: str = "energy") -> np.ndarray:
    """[X, 3] a wrap lighting function of n·l [X] and per-channel wrap w [3]: ``wrap``
    max((x + w)/(1 + w), 0) or ``energy`` max((x + w)/(1 + w)², 0) (McAuley's)."""
    x = np.asarray(n_dot_l, np.float64)[:, None]
    w = np.asarray(w, np.float64).reshape(1, -1)
    den = (1.0 + w) if variant == "wrap" else (1.0 + w) ** 2
    return np.maximum((x + w) / den, 0.0)


def wrap_fit(w, variant: str, engine_w=None) -> tuple[float, np.ndarray, np.ndarray]:
    """An engine's energy-conserving wrap with one scalar wrap fitted to a per-channel one.

    Args:
        w: [3] the fitted wrap; variant: its form (``wrap`` | ``energy``).
        engine_w: the engine's fixed wrap (Filament cloth: 0.5), or None to pick the best in
            [0, 1] (Godot: roughness).

    Returns:
        (the engine's wrap, colour scale k [3] to fold into the albedo, max relative error [3] of
        k·engine(n·l) against the fitted function over n·l ∈ [−1, 1]).
    """
    x = np.linspace(-1.0, 1.0, 2001)
    f = wrap_curve(x, w, variant)

    def fit(we):
        g = wrap_curve(x, np.full(3, we), "energy")
        k = (f * g).sum(0) / np.maximum((g * g).sum(0), 1e-300)
        return k, _rel_max(k * g - f, f)

    cands = [float(engine_w)] if engine_w is not None else np.linspace(0.0, 1.0, 1001)
    best = min(((we, *fit(we)) for we in cands), key=lambda r: float(r[2].max()))
    return float(best[0]), best[1], best[2]


# ---------------------------------------------------------------------------------------------
# engine blocks
# ---------------------------------------------------------------------------------------------

#: engine id -> (what it is, the public reference it follows)
ENGINES = {
    "unreal_subsurface_profile": (
        "Unreal Engine 5 Subsurface Profile asset, Burley mode (bEnableBurley, bEnableMeanFreePath)",
        "FSubsurfaceProfileStruct (Engine/Classes/Engine/SubsurfaceProfile.h, Unreal API reference)"),
    "unreal_separable_profile": (
        "Unreal Engine Subsurface Profile asset, legacy separable mode (Burley off)",
        "FSubsurfaceProfileStruct SubsurfaceColor / FalloffColor / ScatterRadius; kernel as "
        "iryoku/separable-sss SeparableSSS.cpp calculateKernel"),
    "unreal_substrate_slab": (
        "Unreal Engine 5 Substrate Slab BSDF node",
        "UMaterialExpressionSubstrateSlabBSDF, EMaterialSubSurfaceType "
        "(Materials/MaterialExpressionSubstrate.h, Unreal API reference)"),
    "unity_hdrp_diffusion_profile": (
        "Unity HDRP Lit material and its Diffusion Profile asset",
        "Unity-Technologies/Graphics com.unity.render-pipelines.high-definition: "
        "DiffusionProfileSettings.cs, SubsurfaceScattering.hlsl ComputeTransmittanceDisney, "
        "Lit EvaluateTransmittance_Punctual"),
    "filament_material": (
        "Filament material (.mat)",
        "google/filament shaders/src/shading_model_subsurface.fs, shading_model_cloth.fs, brdf.fs"),
    "godot4_base_material": (
        "Godot 4 BaseMaterial3D (StandardMaterial3D)",
        "godotengine/godot servers/rendering/renderer_rd/shaders/scene_forward_lights_inc.glsl "
        "light_compute, effects/subsurface_scattering.glsl, brdf_inc Diffuse_Lambert_Wrap"),
    "gltf": (
        "glTF 2.0 material inputs of the gltf export, as physical quantities (diffuse_reflectance, "
        "diffuse_transmittance [3]; attenuation_per_mm [3]; thickness_mm; transmission_factor); "
        "the export splits them into KHR_materials_diffuse_transmission, KHR_materials_volume and "
        "KHR_materials_ior (difftrans.export.gltf)",
        "Khronos glTF 2.0 with KHR_materials_volume, KHR_materials_diffuse_transmission, "
        "KHR_materials_ior (and KHR_materials_transmission, KHR_materials_specular)"),
}


def error(metric: str, value) -> dict:
    """An approximation's error: what is measured and its value (a number or [3])."""
    v = np.asarray(value, np.float64)
    return {"metric": metric, "value": float(v) if v.ndim == 0 else rounded(v)}


def _json(v):
    if isinstance(v, np.ndarray | np.generic):
        return rounded(v) if np.asarray(v).ndim else round(float(v), 9)
    if isinstance(v, float):
        return round(v, 9)
    return v


def field(value, exact: bool, *, unit: str | None = None, err=None, note: str | None = None,
          divide_by: str | None = None, overridable: bool = False) -> dict:
    """One engine setting: its value, whether it reproduces the fit exactly, and for an
    approximate one its error (an :func:`error` record, or a string saying why it has no number).
    ``divide_by``: the engine multiplies this value by that field (the value is the product);
    ``overridable``: a default (e.g. "no profile") another term of the model may replace.

    Raises:
        ValueError: an approximate field without its error.
    """
    if not exact and err is None:
        raise FieldError("err", "an approximate engine field needs its error (a number or the reason).")
    out = {"value": _json(value), "exact": bool(exact)}
    if unit:
        out["unit"] = unit
    if err is not None and not exact:
        out["error"] = err
    if note:
        out["note"] = note
    if divide_by:
        out["divide_by"] = divide_by
    if overridable:
        out["overridable"] = True
    return out


def engine_block(engine: str, fields: dict, *, derived: str = "", notes=()) -> dict:
    """A block of one engine's settings: ``{"engine", "source", "fields", "exact",
    "derived_from", "notes"}``; ``exact`` when every field is."""
    if engine not in ENGINES:
        raise FieldError("engine", f"unknown engine {engine!r}; use one of {', '.join(ENGINES)}.")
    label, source = ENGINES[engine]
    return {"engine": label, "source": source, "fields": fields,
            "exact": all(f["exact"] for f in fields.values()), "derived_from": derived,
            "notes": list(notes)}


_LAMBERT_NOTE = "Lambert diffuse, metallic 0; specular: see engine.specular (the scene's boundary)"


def opaque_blocks(albedo, *, derived: str = "fitted albedo") -> dict:
    """{engine id: block}: a plain Lambertian material of this albedo in every engine (exact)."""
    a = np.asarray(albedo, np.float64)
    no_sss = "no subsurface profile: the fit has no diffusion"
    return {
        "unreal_subsurface_profile": engine_block("unreal_subsurface_profile", {
            "ShadingModel": field("MSM_DefaultLit", True, note=no_sss, overridable=True),
            "BaseColor": field(a, True, note="Default Lit diffuse is Lambert (Diffuse_Lambert)")},
            derived=derived, notes=[_LAMBERT_NOTE]),
        "unreal_separable_profile": engine_block("unreal_separable_profile", {
            "ShadingModel": field("MSM_DefaultLit", True, note=no_sss, overridable=True),
            "BaseColor": field(a, True)}, derived=derived),
        "unreal_substrate_slab": engine_block("unreal_substrate_slab", {
            "DiffuseAlbedo": field(a, True),
            "SSSMFP": field([0.0, 0.0, 0.0], True, unit="cm", note="no scattering", overridable=True),
            "SubSurfaceType": field("MSS_None", True, overridable=True),
            "F0": field([0.0, 0.0, 0.0], True, note="no specular lobe unless engine.specular"),
            "Roughness": field(0.0, False, err="not quantified: Substrate forces its rough diffuse "
                               "(Diffuse_GGX_Rough), which is Lambert only for smooth microfacets; "
                               "roughness 0 is the closest")}, derived=derived),
        "unity_hdrp_diffusion_profile": engine_block("unity_hdrp_diffusion_profile", {
            "Material Type": field("Standard", True, note="no Diffusion Profile", overridable=True),
            "Base Color": field(a, True), "Metallic": field(0.0, True)}, derived=derived,
            notes=["HDRP Lit's diffuse is Lambert (DiffuseShadingPower 1 only applies to SSS)"]),
        "filament_material": engine_block("filament_material", {
            "shadingModel": field("lit", True, overridable=True), "baseColor": field(a, True),
            "metallic": field(0.0, True)}, derived=derived,
            notes=["Filament's diffuse is Lambert (brdf.fs BRDF_DIFFUSE = DIFFUSE_LAMBERT)"]),
        "godot4_base_material": engine_block("godot4_base_material", {
            "albedo_color": field(a, True), "diffuse_mode": field("DIFFUSE_LAMBERT", True),
            "metallic": field(0.0, True), "subsurf_scatter_enabled": field(False, True, overridable=True)},
            derived=derived),
        "gltf": gltf_block(a, derived=derived),
    }


def gltf_block(reflectance=None, *, reflectance_exact: bool = True, reflectance_err=None,
               derived: str = "", notes=(), **extra) -> dict:
    """The ``gltf`` block of a diffuse term: its diffuse reflectance (Lambertian in glTF) and, as
    an overridable default, no diffuse transmission; ``extra``: further fields (see
    :data:`ENGINES`), each a :func:`field`."""
    fields = {}
    if reflectance is not None:
        fields["diffuse_reflectance"] = field(reflectance, reflectance_exact, err=reflectance_err,
                                              note="glTF's diffuse BRDF is Lambert (baseColor/pi)")
    fields["diffuse_transmittance"] = field([0.0, 0.0, 0.0], True, overridable=True,
                                            note="no transmission in this term")
    fields.update(extra)
    return engine_block("gltf", fields, derived=derived, notes=notes)


def reflectance_profile_blocks(d, albedo, *, d_exact: bool, cdf_error=None, derived: str,
                               r2=None, target_cdf=None, mix=None, technique: str = "") -> dict:
    """{engine id: block} of a diffusion profile (Burley d [3] mm at albedo [3], optionally a sharp
    mix [3]) in every engine that takes one: Unreal Burley and separable profiles, Substrate's
    slab, HDRP's Diffusion Profile.

    Args:
        d_exact: d is the fitted profile itself (Burley); else ``cdf_error`` [3] is the
            radial-CDF distance of the Burley profile to the fitted one.
        r2, target_cdf: the fitted kernel's mean squared radius [3] (mm²) and radial CDF, for the
            separable profile's moment match and its error.
        technique: a note when the fitted model is not a screen-space diffusion (e.g. a LUT).
    """
    d = np.asarray(d, np.float64)
    a = np.asarray(albedo, np.float64)
    mfp = burley_mfp(d, a)
    d_err = None if d_exact else error("max |radial CDF difference| to the fitted kernel", cdf_error)
    mfp_note = ("mean free path = d * s(A), s(A) = 1.85 - A + 7|A - 0.8|^3 (Christensen & Burley "
                "2015, perpendicular incidence; what Unreal's 'Enable Mean Free Path' takes)")
    notes = [technique] if technique else []
    ue = {"ShadingModel": field("MSM_SubsurfaceProfile", True),
          "bEnableBurley": field(True, True), "bEnableMeanFreePath": field(True, True),
          "SurfaceAlbedo": field(a, True, note="also the material's BaseColor"),
          "MeanFreePathColor": field(mfp / max(mfp.max(), 1e-30), d_exact, err=d_err, note=mfp_note),
          "MeanFreePathDistance": field(float(mm_to_cm(mfp.max())), d_exact, unit="cm", err=d_err,
                                        note="1 Unreal unit = 1 cm"),
          "WorldUnitScale": field(UNREAL_WORLD_UNIT_SCALE, False, err=(
              "not verified: the engine default, assumed to mean a scene built at 1 unit = 1 cm "
              "(Unreal documents it only as 'the scale of world/unreal units (cm)')")),
          "TransmissionTintColor": field([0.0, 0.0, 0.0], True, note="the fit has no transmission",
                                         overridable=True),
          "ExtinctionScale": field(1.0, True, note="transmission off", overridable=True)}
    if mix is not None and np.size(mix):
        ue["Tint"] = field(1.0 - np.asarray(mix, np.float64), True,
                           note="share of the SSS-filtered image = 1 - the fitted sharp mix")
    else:
        ue["Tint"] = field([1.0, 1.0, 1.0], True)
    out = {"unreal_subsurface_profile": engine_block("unreal_subsurface_profile", ue,
                                                     derived=derived, notes=notes)}
    if r2 is not None:
        sep = separable_fit(r2, target_cdf)
        strength, cross = separable_strength(mix if mix is not None and np.size(mix) else np.zeros(3))
        f = sep["falloff"]
        ferr = error("max |radial CDF difference| of the separable kernel to the fitted one",
                     sep["cdf_error"]) if "cdf_error" in sep else "not computed"
        fields = {
            "ShadingModel": field("MSM_SubsurfaceProfile", True),
            "bEnableBurley": field(False, True),
            "SubsurfaceColor": field(strength, bool(np.all(cross < 1e-9)),
                                     err=error("share blurred along one axis only, 2 s (1 - s)", cross),
                                     note="strength: each pass keeps 1 - s sharp, (1 - s)^2 = the "
                                          "fitted mix"),
            "FalloffColor": field(f, False, err=ferr, note="moment-matched: the kernel's mean "
                                  "squared radius equals the fitted one per channel"
                                  + ("; below Unreal's 0.009 clamp in some channel"
                                     if np.any(f < 0.009) else "")),
            "ScatterRadius": field(float(mm_to_cm(sep["scatter_radius_mm"])), False, unit="cm",
                                   err="not quantified: Unreal scales the kernel with its own "
                                       "projection constants; SeparableSSS's sssWidth is this "
                                       "radius (the kernel spans +-3 units of sssWidth / 3)")}
        out["unreal_separable_profile"] = engine_block(
            "unreal_separable_profile", fields, derived=derived,
            notes=notes + ["two 1D passes of d'Eon's skin Gaussians narrowed per channel: a "
                           "separable approximation of the 2D kernel (Jimenez et al. 2015)"])
    sub = {"SubSurfaceType": field("MSS_Diffusion", True,
                                   note="no Subsurface Profile: the slab's own SSS MFP"),
           "DiffuseAlbedo": field(a, True),
           "SSSMFP": field(substrate_sss_mfp_cm(d, a), d_exact, unit="cm", err=d_err, note=mfp_note),
           "SSSMFPScale": field(1.0, True)}
    out["unreal_substrate_slab"] = engine_block("unreal_substrate_slab", sub, derived=derived,
                                                notes=notes)
    hd = {"Material Type": field("Subsurface Scattering", True),
          "Scattering Distance": field(d, d_exact, unit="mm", err=d_err,
                                       note="HDRP's Burley shape S = 1/d; colour = d / max d, "
                                            "multiplier = max d"),
          "Scattering Color": field(d / max(d.max(), 1e-30), d_exact, err=d_err),
          "Scattering Distance Multiplier": field(float(d.max()), d_exact, unit="mm", err=d_err),
          "World Scale": field(HDRP_WORLD_SCALE, True, unit="m per unit",
                               note="a scene imported at difftrans's 1 unit = 1 mm (1.0 for a mesh "
                                    "in metres, e.g. the glTF export)"),
          "Texturing Mode": field("Post-Scatter", True, note="the fit multiplies the albedo after "
                                  "the blur: (albedo/pi) blur(E)"),
          "Base Color": field(a, True),
          "Transmission": field(False, True, note="material feature off: the fit has none",
                                 overridable=True)}
    out["unity_hdrp_diffusion_profile"] = engine_block("unity_hdrp_diffusion_profile", hd,
                                                       derived=derived, notes=notes)
    out["gltf"] = gltf_block(a, reflectance_exact=False, reflectance_err=(
        "not quantified: glTF 2.0 has no diffusion profile (KHR_materials_volume_scatter, a "
        "draft, would carry one); a viewer shows the albedo unblurred"), derived=derived)
    return out


# ---------------------------------------------------------------------------------------------
# the legacy ``subsurface_profile`` entry (kept for engine.json readers of version 1)
# ---------------------------------------------------------------------------------------------


def profile_settings(d, albedo, exact: bool, derived: str, mix=None) -> dict:
    """HDRP and Unreal subsurface-profile settings of a per-channel Burley d (mm)."""
    d = np.asarray(d, np.float64)
    out = {"burley_d_mm": rounded(d), "exact": exact, "derived_from": derived}
    out["unity_hdrp"] = {
        "scattering_distance_mm": rounded(d), "scattering_color": rounded(d / max(d.max(), 1e-30)),
        "multiplier_mm": float(d.max()),
        "note": "HDRP Diffusion Profile (Burley): shape parameter s = 1/d; distances in mm at World Scale 1"}
    if albedo is not None:
        a = np.asarray(albedo, np.float64)
        mfp = d * searchlight_scale(a)
        ue = {"surface_albedo": rounded(a), "enable_mean_free_path": True,
              "mean_free_path_mm": rounded(mfp), "mean_free_path_color": rounded(mfp / max(mfp.max(), 1e-30)),
              "mean_free_path_distance_cm": float(mfp.max() / 10.0),
              "note": "Unreal Subsurface Profile (Burley): mean free path = d * s(A), "
                      "s(A) = 1.85 - A + 7|A - 0.8|^3; distances in cm assume 1 unit = 1 cm "
                      "(adjust World Unit Scale otherwise)"}
        if mix is not None and np.size(mix):
            ue["tint"] = rounded(1.0 - np.asarray(mix, np.float64))
            ue["tint_note"] = "Tint = share of the blurred image = 1 - the fitted sharp mix (non-physical in UE too)"
        out["unreal"] = ue
    return out


def kernel_profile(kernel: str, p, with_mix: bool) -> dict:
    """:func:`profile_settings` of a fitted kernel: ``burley`` (fields d, albedo), ``gauss``
    (sigma, albedo) or ``gaussians`` (variances, weights, albedo); ``mix`` when ``with_mix``.
    An approximate profile also gives ``radial_cdf_max_error`` [3] (see
    :func:`moment_matched_burley`)."""
    mix = getattr(p, "mix", None) if with_mix else None
    d, exact, ks, how = kernel_burley_d(kernel, p)
    out = profile_settings(d, p.albedo, exact, how, mix)
    if not exact:
        out["radial_cdf_max_error"] = rounded(ks)
    return out


def kernel_profile_blocks(kernel: str, p, with_mix: bool, technique: str = "") -> dict:
    """:func:`reflectance_profile_blocks` of a fitted kernel (see :func:`kernel_profile`)."""
    mix = getattr(p, "mix", None) if with_mix else None
    d, exact, ks, how = kernel_burley_d(kernel, p)
    return reflectance_profile_blocks(
        d, p.albedo, d_exact=exact, cdf_error=ks, derived=how, r2=_kernel_r2(kernel, p),
        target_cdf=lambda r: _kernel_cdf(kernel, p, r), mix=mix, technique=technique)
