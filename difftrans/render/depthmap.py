"""Depth-map translucency (Hery; Green, GPU Gems ch. 16): light transmitted through the object,
with the thickness measured from the light's depth map as in shadow mapping.

For each shaded point p the thickness t is distance(light, p) − depth(proj p) − bias (the real
lookup: map resolution, bias and bilinear/nearest filtering are options), and the transmitted
radiance is L = (1/π) · E · T(t) · [Fresnel], added to a front-lit diffuse term (Lambert or wrap,
composed by the model). Transmission profiles T(t), per RGB channel:

* ``ramp``: a fitted colour ramp of K texels over t ∈ [0, t_max] (linear interpolation; clamped
  beyond; optionally constrained non-increasing, as physics demands);
* ``exp``: A · exp(−σ t);
* ``burley``: (A/4)(e^{−t/d} + 3e^{−t/3d}) (Christensen & Burley 2015; T(0) = A).

``fresnel`` multiplies by the Fresnel transmittances at the entry point (normal read from the map)
and at the exit towards the viewer, 1 − F(cos, η). ``thickness = "exact"`` swaps the map for the
ray-cast entry distance (no sampling error) and ``"inside"`` for the true in-medium length, so a
study can separate the technique's error from its sampling error.

Conventions: t and t_max in mm, σ in mm⁻¹, d in mm, E in W/mm², output [Hk, Wk, 3].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError, InputError
from . import shadowmap
from .constraints import MonotoneDecreasing, Positive
from .diffuse import BIAS_OPTION
from .model import SHADOW_BIAS, Prior
from .numerics import dot
from .profiles import (
    HDRP_TRANSMISSION_WRAP,
    HDRP_WORLD_SCALE,
    burley_mfp,
    burley_transmission_fit,
    engine_block,
    error,
    exponential_fit,
    field,
    godot_transmittance_fit,
    mm_to_cm,
    mm_to_m,
)
from .ramps import ramp_lookup, ramp_positions
from .specular import fresnel_transmittance
from .term import Axis, GLNeeds, Option, Param, Term, TermKind

__all__ = ["RampTransmission", "ExpTransmission", "BurleyTransmission", "transmission_term",
           "transmission_profile", "TRANSMISSION_PROFILES", "THICKNESS_SOURCES", "TRANSMISSION",
           "T_MAX_DEFAULT", "profile_params", "fresnel_shader_lines"]

TRANSMISSION_PROFILES = ("ramp", "exp", "burley")
THICKNESS_SOURCES = ("map", "exact", "inside")
#: thickness a ramp spans without a scene prior, mm (with one: the object's diameter)
T_MAX_DEFAULT = 20.0


class RampTransmission(NamedTuple):
    ramp: jax.Array  # [K, 3] transmittance at t_k = k·t_max/(K−1)


class ExpTransmission(NamedTuple):
    amplitude: jax.Array  # [3] T(0)
    sigma: jax.Array  # [3] extinction, mm⁻¹


class BurleyTransmission(NamedTuple):
    amplitude: jax.Array  # [3] A = T(0)
    d: jax.Array  # [3] shape parameter, mm


def transmission_profile(params, t, profile: str, t_max: float):
    """T(t) [..., 3] for thickness t [...] (mm)."""
    if profile == "ramp":
        return ramp_lookup(params.ramp, t, 0.0, t_max)
    tt = t[..., None]
    if profile == "exp":
        return params.amplitude * jnp.exp(-params.sigma * tt)
    if profile == "burley":
        d = params.d
        return 0.25 * params.amplitude * (jnp.exp(-tt / d) + 3.0 * jnp.exp(-tt / (3.0 * d)))
    raise ValueError(f"transmission profile: use one of {TRANSMISSION_PROFILES}, got {profile!r}.")


def _guess(prior: Prior, profile: str, ramp_size: int, t_max: float):
    m = prior.material
    # diffusion theory: transmitted flux falls as exp(−σ_tr t)
    sig = np.maximum(m.sigma_tr, 1e-3)
    # front-lit points have t ≈ 0 and already get the diffuse term, so T(0) starts small
    amp = np.clip(0.1 * m.reduced_albedo, 0.01, 0.9)
    return profile_params(profile, amp, sig, ramp_size, t_max)


def profile_params(profile: str, amp, sig, ramp_size: int, t_max: float):
    """The ``profile``'s parameters for the curve T(t) = amp·exp(−sig·t) (amp, sig [3]; sig in
    1/mm): the ramp sampled at its knots over [0, t_max] (floored at 1e-4), the exponential
    itself, or Burley's shape with d = 1/sig (floored at 0.01 mm)."""
    if profile == "ramp":
        t = np.asarray(ramp_positions(ramp_size, 0.0, t_max))[:, None]
        return RampTransmission(jnp.asarray(np.maximum(amp * np.exp(-sig * t), 1e-4), jnp.float32))
    if profile == "exp":
        return ExpTransmission(jnp.asarray(amp, jnp.float32), jnp.asarray(sig, jnp.float32))
    return BurleyTransmission(jnp.asarray(amp, jnp.float32),
                              jnp.asarray(np.maximum(1.0 / sig, 1e-2), jnp.float32))


def _thickness(buffers, light, source: str, bias: float, filtering: str):
    p = buffers.screen.position
    if source == "map":
        return shadowmap.depth_thickness(light.depth_map, p, bias, filtering)
    if source == "exact":
        return light.exact.entry_thickness
    return light.exact.inside_length


def transmission_term(profile: str = "ramp", ramp_size: int = 8, t_max: float | None = None,
                      monotone: bool = True, fresnel: bool = False, bias: float = SHADOW_BIAS,
                      filtering: str = "bilinear", thickness: str = "map",
                      name: str = "transmission") -> Term:
    """The depth-map transmission term.

    Args:
        profile: ``ramp``, ``exp`` or ``burley``.
        ramp_size: K ramp texels (``ramp``).
        t_max: thickness the ramp spans, mm (None: :data:`T_MAX_DEFAULT`; the model factory
            sets the scene's scale).
        monotone: constrain the ramp to be non-increasing in t.
        fresnel: Fresnel transmittance at entry and exit.
        bias: depth bias subtracted from the thickness, mm.
        filtering: ``bilinear`` or ``nearest`` depth-map sampling.
        thickness: ``map`` (the technique), ``exact`` (ray-cast entry distance) or ``inside``
            (true in-medium length).
    """
    if profile not in TRANSMISSION_PROFILES:
        raise InputError(f"transmission profile: use one of {TRANSMISSION_PROFILES}, got {profile!r}.")
    if thickness not in THICKNESS_SOURCES:
        raise FieldError("thickness", f"use one of {THICKNESS_SOURCES}, got {thickness!r}.")
    if filtering not in ("bilinear", "nearest"):
        raise FieldError("filtering", f"use 'bilinear' or 'nearest', got {filtering!r}.")
    if profile == "ramp" and ramp_size < 1:
        raise FieldError("ramp_size", f"need >= 1 texel, got {ramp_size}.")
    t_max = float(t_max if t_max is not None else T_MAX_DEFAULT)
    passes = {"depth_map"} if thickness == "map" else {"exact"}
    if profile == "ramp":
        cons = RampTransmission(Param((ramp_size, 3), MonotoneDecreasing() if monotone else Positive(),
                                      "unitless", "transmittance T(t) (radiance = T/pi * E)",
                                      axes=(Axis("thickness", "mm", 0.0, t_max),)))
    elif profile == "exp":
        cons = ExpTransmission(Param((3,), Positive(), "unitless", "transmittance at zero thickness T(0)"),
                               Param((3,), Positive(), "1/mm", "extinction coefficient"))
    else:
        cons = BurleyTransmission(Param((3,), Positive(), "unitless", "transmittance at zero thickness T(0)"),
                                  Param((3,), Positive(floor=1e-3), "mm", "Burley shape parameter d"))

    def render(p, buffers, light, sh, aux=None):
        t = _thickness(buffers, light, thickness, bias, filtering)
        trans = transmission_profile(p, t, profile, t_max)
        if fresnel:
            s = buffers.screen
            if thickness == "map":
                n_in = shadowmap.entry_normal(light.depth_map, s.position)
            else:  # without a map, the exit normal flipped is the best local guess
                n_in = -s.normal
            t_in = fresnel_transmittance(jnp.abs(dot(n_in, sh.wi)), buffers.eta)
            t_out = fresnel_transmittance(jnp.abs(dot(s.normal, s.view)), buffers.eta)
            trans = trans * t_in * t_out
        return sh.mask * trans * sh.irradiance / jnp.pi

    return Term(spec=TRANSMISSION, name=name, params=cons,
                init=lambda prior: _guess(prior, profile, ramp_size, t_max), render=render,
                passes=frozenset(passes),
                options={"profile": profile, "ramp_size": ramp_size if profile == "ramp" else 0,
                         "t_max": t_max, "monotone": monotone, "fresnel": fresnel, "bias": bias,
                         "filtering": filtering, "thickness": thickness})


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def fresnel_shader_lines(b, fresnel: bool) -> str:
    """The shader lines that weight ``trans`` by the two interface transmittances (entry at the
    depth map's entry normal, exit towards the viewer), requesting their helpers; "" when off."""
    if not fresnel:
        return ""
    b.need("fresnel", "depth_normal")
    return ("    $f3 n_in = dt_depth_entry_normal(s.position);\n"
            "    trans = trans * ((1.0 - dt_fresnel(abs(dot(n_in, inc.wi)), DT_ETA))\n"
            "                   * (1.0 - dt_fresnel(abs(dot(s.normal, s.view)), DT_ETA)));\n")


def _shader(b, t, p):
    o = t.options
    T = t.name
    b.need("depth")
    if o["thickness"] != "map":
        b.notes.append(f"{T}: the fit read the thickness from ray casts (thickness = "
                       f"{o['thickness']!r}); a game has only the depth map, which this shader uses "
                       "(expect its sampling error on top of the fit's).")
    b.const("float", b.upper(T, "bias"), o["bias"], "depth bias subtracted from the thickness, mm")
    b.const("float", b.upper(T, "t_max"), o["t_max"], "thickness the ramp spans (0 .. t_max), mm")
    prof = o["profile"]
    if prof == "ramp":
        profile = b.lookup(f"{T}.ramp", "t", "0.0", b.upper(T, "t_max"))
        what = "T(t) = ramp(t) over t in [0, t_max]"
    elif prof == "exp":
        b.vec(T, "amplitude", "T(0): transmittance at zero thickness")
        b.vec(T, "sigma", "extinction sigma, 1/mm")
        profile = f"{b.upper(T, 'amplitude')} * exp(-{b.upper(T, 'sigma')} * t)"
        what = "T(t) = A exp(-sigma t)"
    else:
        b.vec(T, "amplitude", "A = T(0): transmittance at zero thickness")
        b.vec(T, "d", "Burley shape parameter d, mm")
        D = b.upper(T, "d")
        profile = (f"0.25 * {b.upper(T, 'amplitude')} * (exp(-$v3(t) / {D}) + 3.0 * "
                   f"exp(-$v3(t) / (3.0 * {D})))")
        what = "T(t) = (A/4)(exp(-t/d) + 3 exp(-t/3d))"
    fresnel = fresnel_shader_lines(b, o["fresnel"])
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // depth-map translucency: ${what}; L = T(t) E / pi [x entry and exit Fresnel transmittance]
    float t = dt_depth_thickness(s.position, ${B});
    $f3 trans = ${profile};
${fresnel}    return trans * inc.irradiance / DT_PI;
}
""", T=T, B=b.upper(T, "bias"), profile=b.r(profile), fresnel=b.r(fresnel), what=what))
    b.depth_filter = o["filtering"]


def _rgb(x) -> list:
    return np.round(np.asarray(x, np.float64), 9).tolist()


def _engine(t, p) -> tuple[dict, list[str]]:
    o = t.options
    prof = o["profile"]
    t_max = float(o["t_max"])
    ts = np.array([0.0, 0.25, 0.5]) * t_max
    vals = np.asarray(transmission_profile(p, jnp.asarray(ts, jnp.float32), prof, t_max), np.float64)
    tint = {f"{x:g}mm": _rgb(v / max(v.max(), 1e-30)) for x, v in zip(ts, vals, strict=True)}
    out = {"profile": prof, "bias_mm": float(o["bias"]), "t_max_mm": t_max, "fresnel": bool(o["fresnel"]),
           "transmission_tint": tint,
           "tint_note": "normalised colour of T(t) at these thicknesses (e.g. Unreal's Transmission Tint Color)"}
    missing = []
    if prof == "exp":
        out["exponential"] = {"amplitude": _rgb(p.amplitude), "extinction_per_mm": _rgb(p.sigma),
                              "exact": True}
    elif prof == "burley":
        out["burley"] = {"amplitude": _rgb(p.amplitude), "d_mm": _rgb(p.d), "exact": True,
                         "note": "the Burley profile along the thickness: HDRP thick-object "
                                 "transmission evaluates its profile the same way"}
    else:
        ramp = np.asarray(p.ramp, np.float64)
        x = np.linspace(0.0, t_max, ramp.shape[0])
        sig, amp, rms = [], [], []
        for c in range(3):
            ok = ramp[:, c] > 1e-6
            if ok.sum() >= 2:
                k, b0 = np.polyfit(x[ok], np.log(ramp[ok, c]), 1)
                sig.append(float(-k))
                amp.append(float(np.exp(b0)))
                rms.append(float(np.sqrt(np.mean((np.log(ramp[ok, c]) - (k * x[ok] + b0)) ** 2))))
            else:
                sig.append(float("nan"))
                amp.append(float(ramp[0, c]))
                rms.append(float("nan"))
        out["exponential"] = {"amplitude": _rgb(amp), "extinction_per_mm": [round(s, 9) for s in sig],
                              "log_rms_error": rms, "exact": False,
                              "note": "log-linear fit to the ramp texels (texels below 1e-6 ignored)"}
        missing.append("transmission: the fitted ramp is a free-form T(t); engines take an exponential / "
                       "profile-derived transmission, so the ramp maps only through its exponential fit "
                       "(or bind the exported ramp texture with the exported shader)")
    if o["thickness"] != "map":
        missing.append(f"transmission: fitted with ray-cast thickness ({o['thickness']}); a game's depth "
                       "map adds its own sampling error")
    missing.append("transmission: engines derive transmission from the diffusion profile and a "
                   "(baked or shadow-map) thickness; they have no free per-channel T(t), so the tint "
                   "and extinction above are guidance, not an exact setting")
    if o["fresnel"]:
        missing.append("transmission: the fitted entry/exit Fresnel transmittance has no engine "
                       "setting (HDRP, Godot and Unreal transmit without it); its mean folds into "
                       "the tint only approximately")
    return {"transmission": out, "engines": _blocks(t, p)}, missing


_NO_CURVE = ("engines take T(t) from a profile; this fitted curve has no positive samples to fit "
             "one to")


def _blocks(t, p) -> dict:
    """Engine blocks of the fitted T(t) (its samples over 0 .. t_max): HDRP thick-object
    transmission (an exponential beyond the baked thickness), Godot 4's Gaussian transmittance and
    Unreal's Burley transmission (fits, with their errors)."""
    o = t.options
    prof, t_max = o["profile"], float(o["t_max"])
    ts = np.linspace(0.0, t_max, 129)
    curve = np.asarray(transmission_profile(p, jnp.asarray(ts, jnp.float32), prof, t_max), np.float64)
    out = {
        "unreal_substrate_slab": "Substrate takes thick-object transmission from a Subsurface Profile "
                                 "(MSS_DiffusionProfile, see unreal_subsurface_profile); its slab "
                                 "Thickness is one constant, not a shadow-map thickness curve",
        "unreal_separable_profile": "the legacy separable profile has no transmission settings",
        "filament_material": "Filament's subsurface model reads one material thickness in [0, 1] "
                             "(no light-dependent thickness from a depth map)",
    }
    amp, sig, rms = exponential_fit(ts, curve)
    if np.all(np.isfinite(sig)) and np.all(sig > 0):
        w = HDRP_TRANSMISSION_WRAP
        d_h = 1.0 / (3.0 * sig)
        e_exact = prof == "exp"
        e_err = error("log-RMS error of the exponential fit A exp(-sigma t) to T(t) over 0..t_max", rms)
        out["gltf"] = engine_block("gltf", {
            "diffuse_transmittance": field(amp, False, err=error(
                "max relative deviation over the back side (n.l in [-1, 0]) of glTF's Lambertian "
                "transmission |n.l| from the fit's 1 (no cosine)", 1.0),
                note="T(0) = A of the exponential fit (exact at n.l = -1)"),
            "attenuation_per_mm": field(sig, e_exact, unit="1/mm", err=e_err,
                                        note="Beer-Lambert exp(-sigma t) through the volume"),
            "thickness_mm": field(t_max, False, unit="mm", err=(
                "not quantified: a rasteriser attenuates by this one thickness (the ramp's range "
                "t_max); the fit reads the thickness per light from the depth map (a path tracer "
                "uses the mesh's own)"))},
            derived="exponential fit of the fitted T(t) over 0..t_max")
        out["unity_hdrp_diffusion_profile"] = engine_block("unity_hdrp_diffusion_profile", {
            "Material Type": field("Translucent", True, overridable=True,
                                   note="or Subsurface Scattering with Transmission on, when "
                                        "another term blurs the reflection"),
            "Transmission": field(True, True),
            "Transmission Mode": field("Thick Object", False, err=(
                "directional lights: HDRP's thick mode reads no shadow-map thickness for them and "
                "uses the baked thickness (0 here, so T(0) everywhere)")),
            "Thickness Remap": field([0.0, 0.0], True, unit="mm",
                                     note="baked thickness 0: the shadow map's thickness everywhere"),
            "Scattering Distance": field(d_h, e_exact, unit="mm", err=e_err,
                                         note="beyond the baked thickness HDRP attenuates by "
                                              "exp(-t S/3), S = 1/d (EvaluateTransmittance_Punctual): "
                                              "d = 1/(3 sigma)"),
            "Scattering Color": field(d_h / d_h.max(), e_exact, err=e_err),
            "Scattering Distance Multiplier": field(float(d_h.max()), e_exact, unit="mm", err=e_err),
            "World Scale": field(HDRP_WORLD_SCALE, True, unit="m per unit",
                                 note="thickness in mm at 1 unit = 1 mm (1.0 for a mesh in metres)"),
            "Transmission Tint": field(amp * (1.0 + w), False, divide_by="Base Color", err=error(
                "max relative deviation over the back side (n.l in [-1, 0]) of HDRP's factor "
                "(1 + w) saturate((w - n.l)/(1 + w)^2), w = sin 15 deg, from the fit's 1", 1.0 / (1.0 + w)),
                note="T(0) (1 + w): HDRP multiplies the transmitted light by its back-side wrap and "
                     "the albedo; exact at n.l = -1")},
            derived="exponential fit of the fitted T(t) (thick-object mode, baked thickness 0)")
    else:
        out["unity_hdrp_diffusion_profile"] = out["gltf"] = _NO_CURVE
    if np.any(curve > 0):
        g = godot_transmittance_fit(ts, curve)
        g_err = error("max |Godot transmittance - fitted T(t)| / max T over 0..t_max, per channel",
                      g["max_rel_error"])
        out["godot4_base_material"] = engine_block("godot4_base_material", {
            "subsurf_scatter_transmittance_enabled": field(True, True),
            "subsurf_scatter_skin_mode": field(False, True),
            "subsurf_scatter_transmittance_color": field(
                np.append(g["color"], 1.0), False, err=g_err, divide_by="albedo_color",
                note="rgba, a = 1: Godot adds exp(-(8.25 z/depth)^2) rgb a E/pi and multiplies the "
                     "diffuse light by albedo_color (scene_forward_lights_inc.glsl light_compute)"),
            "subsurf_scatter_transmittance_depth": field(
                float(mm_to_m(g["depth_mm"])), False, unit="m", err=g_err,
                note=f"for a scene at 1 unit = 1 m ({g['depth_mm']:.6g} at 1 unit = 1 mm): z is the "
                     "shadow-map thickness in world units"),
            "subsurf_scatter_transmittance_boost": field(1.0, False, err=error(
                "max relative deviation of clamp(boost - n.l, 0, 1) from the fit's 1 on the lit "
                "side (n.l in (0, 1]); exact for n.l <= 0", 1.0),
                note="the lit side's thickness is ~0, so T(0) there is scaled by 1 - n.l")},
            derived="least-squares Gaussian fit of the fitted T(t) over 0..t_max")
        a_b, d_b, err_b = burley_transmission_fit(ts, curve)
        albedo = np.clip(a_b, 0.0, 1.0)
        mfp = burley_mfp(d_b, albedo)
        b_err = error("max |Burley (A/4)(e^(-t/d) + 3e^(-t/3d)) - fitted T(t)| / max T over "
                      "0..t_max", err_b) | {
            "assumes": "Unreal's transmission evaluates the Burley profile of the mean free path "
                       "(searchlight scaling of SurfaceAlbedo) along the shadow-map thickness, "
                       "tinted by TransmissionTintColor; not verified against the engine"}
        out["unreal_subsurface_profile"] = engine_block("unreal_subsurface_profile", {
            "ShadingModel": field("MSM_SubsurfaceProfile", True),
            "bEnableBurley": field(True, True), "bEnableMeanFreePath": field(True, True),
            "SurfaceAlbedo": field(albedo, False, err=b_err,
                                   note="the transmission amplitude as the searchlight albedo"),
            "MeanFreePathColor": field(mfp / max(float(mfp.max()), 1e-30), False, err=b_err),
            "MeanFreePathDistance": field(float(mm_to_cm(mfp.max())), False, unit="cm", err=b_err),
            "TransmissionTintColor": field(a_b, False, err=b_err),
            "ExtinctionScale": field(1.0, False, err=b_err)},
            derived="least-squares Burley transmission fit of the fitted T(t)",
            notes=["Unreal's profile also blurs the reflection by this mean free path; the fitted "
                   "front term is not blurred"])
    else:
        out["godot4_base_material"] = out["unreal_subsurface_profile"] = _NO_CURVE
    return out


def _gl(t) -> GLNeeds:
    o = t.options
    return GLNeeds(depth_map=True, depth_normal=bool(o["fresnel"]),
                   nearest_depth_ties=o["filtering"] == "nearest",
                   game_options={"thickness": "map"} if o["thickness"] != "map" else {})


def t_max_prior(prior) -> float:
    """The scene-scaled default of a ``t_max`` option: the prior's thickness scale, mm."""
    return float(prior.thickness_scale)


def _off(term: Term, prior: Prior):
    """T ≡ 0, so the term adds nothing: a zero ramp (valid for both ramp constraints), or a
    zero amplitude T(0) with the initial guess's σ or d (a width must stay > 0)."""
    p = term.init(prior)
    if term.options["profile"] == "ramp":
        return RampTransmission(jnp.zeros_like(p.ramp))
    return p._replace(amplitude=jnp.zeros_like(p.amplitude))


TRANSMISSION = TermKind(
    name="transmission",
    summary="light through the object, thickness from the light's depth map, T(t) per channel",
    source="Hery; Green, GPU Gems ch. 16 (depth-map translucency); Christensen & Burley 2015",
    options=(
        Option("profile", "ramp", "str", choices=TRANSMISSION_PROFILES, help="T(t) form"),
        Option("ramp_size", 8, "int", lo=1, hi=256, help="ramp texels"),
        Option("t_max", T_MAX_DEFAULT, "float", lo=1e-3, hi=1e5, prior=t_max_prior,
               help="thickness the ramp spans, mm"),
        Option("monotone", True, "bool", help="ramp non-increasing in t"),
        Option("fresnel", False, "bool", help="entry and exit Fresnel transmittance"),
        BIAS_OPTION,
        Option("filtering", "bilinear", "str", choices=("bilinear", "nearest"), help="depth-map taps"),
        Option("thickness", "map", "str", choices=THICKNESS_SOURCES,
               help="map (the technique) | exact | inside (ray-cast references)"),
    ),
    build=transmission_term, shader=_shader, engine=_engine, gl=_gl, off=_off)
