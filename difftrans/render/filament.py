"""Filament's subsurface shading model (google/filament ``shaders/src/shading_model_subsurface.fs``;
material inputs and defaults in ``material_inputs.fs``: subsurfaceColor 1, subsurfacePower 12.234,
thickness 0.5; ``getSubsurfacePixelParams`` saturates the thickness; ``brdf.fs``: the diffuse BRDF
is Fd_Lambert = 1/π by default).

Per light, with l towards the light, v towards the viewer, E the irradiance on a surface facing
the light and Filament's NoL = saturate(n·l):

    front = baseColor/π · NoL · V                          (Fd · NoL · occlusion; V: the shadow map)
    fwd   = exp2(saturate(v·(−l))·p − p)                   (a spherical-Gaussian stand-in for the
                                                            forward lobe pow(v·(−l), p))
    back  = saturate(NoL·t + 1 − t) · 0.5
    sss   = subsurfaceColor · mix(back, 1, fwd) · (1 − t) / π
    L     = E · (front + sss)

As in Filament, only the front term is shadowed (its source: "TODO: apply occlusion to the
transmitted light"), and the shadow map is read only where NoL > 0 (the front term is 0
elsewhere). Filament's specular lobe Fr is not part of this term: the scenes' boundary adds its
own known GGX lobe (rough dielectrics) or none, as for every model.

Thickness t ∈ [0, 1] (0 thin: light passes; 1 thick: no subsurface term), option ``thickness``:

* ``constant`` (default): one fitted t, Filament's per-material constant;
* ``map``: a per-sample t = saturate(d / range), d the light's depth-map thickness (mm, bias
  subtracted, bilinear taps as :func:`~difftrans.render.shadowmap.depth_thickness`) and ``range``
  a fitted length (mm): Filament takes ``thickness`` per fragment, so a game can feed it from a
  shadow-map thickness normalised by a range (Filament itself has no such input; see the engine
  mapping).

Conventions: colours linear RGB in [0, 1]; p unitless (exponent of the lobe); range in mm; E in
W/mm²; output [Hk, Wk, 3] radiance.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError
from . import shadowmap
from .constraints import Positive, Unit
from .depthmap import T_MAX_DEFAULT
from .diffuse import ALBEDO, BIAS_OPTION, albedo_guess, shadows_option
from .model import SHADOW_BIAS, Prior, screen_visibility
from .numerics import dot, saturate
from .profiles import engine_block, field, rounded
from .term import GLNeeds, Nesting, Option, Param, Term, TermKind

__all__ = ["FilamentParams", "FilamentMapParams", "filament_term", "filament_lobes",
           "THICKNESS_MODES", "FILAMENT", "FILAMENT_POWER_DEFAULT", "FILAMENT_THICKNESS_DEFAULT"]

THICKNESS_MODES = ("constant", "map")
#: Filament's defaults of the subsurface model's inputs (material_inputs.fs)
FILAMENT_POWER_DEFAULT = 12.234
FILAMENT_THICKNESS_DEFAULT = 0.5


class FilamentParams(NamedTuple):
    albedo: jax.Array  # [3] baseColor (dielectric: the diffuse albedo)
    subsurface_color: jax.Array  # [3] subsurfaceColor
    subsurface_power: jax.Array  # [1] subsurfacePower p
    thickness: jax.Array  # [1] thickness t in (0, 1)


class FilamentMapParams(NamedTuple):
    albedo: jax.Array  # [3]
    subsurface_color: jax.Array  # [3]
    subsurface_power: jax.Array  # [1]
    thickness_range: jax.Array  # [1] mm: t = saturate(depth-map thickness / range)


def filament_lobes(n_dot_l, v_dot_minus_l, power, thickness):
    """(NoL, mix(back, 1, fwd)·(1 − t)) of Filament's subsurface model; inputs broadcast."""
    nol = saturate(n_dot_l)
    fwd = jnp.exp2(saturate(v_dot_minus_l) * power - power)
    back = saturate(nol * thickness + (1.0 - thickness)) * 0.5
    return nol, (back * (1.0 - fwd) + fwd) * (1.0 - thickness)


def _guess(prior: Prior, thickness: str):
    albedo = albedo_guess(prior)
    # light that crossed the surface twice (in, and out on the far side) is tinted twice: albedo²
    colour = jnp.asarray(np.clip(np.asarray(albedo) ** 2, 0.02, 0.98), jnp.float32)
    power = jnp.full((1,), FILAMENT_POWER_DEFAULT, jnp.float32)
    if thickness == "map":
        return FilamentMapParams(albedo, colour, power,
                                 jnp.full((1,), float(prior.thickness_scale), jnp.float32))
    return FilamentParams(albedo, colour, power, jnp.full((1,), FILAMENT_THICKNESS_DEFAULT, jnp.float32))


def filament_term(thickness: str = "constant", shadows: bool = True, bias: float = SHADOW_BIAS,
                  name: str = "filament") -> Term:
    """Filament's subsurface model (see the module docstring).

    Args:
        thickness: ``constant`` (a fitted t) or ``map`` (t from the light's depth map / a range).
        shadows: shadow-map visibility of the front (Lambert) term.
        bias: shadow-map and depth-map bias, mm.
    """
    if thickness not in THICKNESS_MODES:
        raise FieldError("thickness", f"use one of {', '.join(THICKNESS_MODES)}, got {thickness!r}.")
    colour = Param((3,), Unit(), "unitless", "Filament subsurfaceColor, linear RGB (0..1)")
    power = Param((1,), Positive(), "unitless",
                  "Filament subsurfacePower p: forward lobe exp2(saturate(v.-l) p - p)")
    if thickness == "map":
        cons = FilamentMapParams(ALBEDO, colour, power, Param(
            (1,), Positive(floor=1e-3), "mm",
            "thickness range: t = saturate(depth-map thickness / range)"))
    else:
        cons = FilamentParams(ALBEDO, colour, power, Param(
            (1,), Unit(), "unitless", "Filament thickness t (0 thin .. 1 thick)"))

    def render(p, buffers, light, sh, aux=None):
        s = buffers.screen
        if thickness == "map":
            d = shadowmap.depth_thickness(light.depth_map, s.position, bias)[..., None]
            t = saturate(d / p.thickness_range)
        else:
            t = p.thickness
        nol, sss = filament_lobes(sh.n_dot_l, dot(s.view, -sh.wi), p.subsurface_power, t)
        vis = screen_visibility(buffers, light, bias) if shadows else 1.0
        front = p.albedo * (nol * vis)
        return sh.mask * ((front + p.subsurface_color * sss) / jnp.pi * sh.irradiance)

    passes = ({"shadow_map"} if shadows else set()) | ({"depth_map"} if thickness == "map" else set())
    return Term(spec=FILAMENT, name=name, params=cons, init=lambda prior: _guess(prior, thickness),
                render=render, passes=frozenset(passes),
                options={"thickness": thickness, "shadows": shadows, "bias": bias},
                shadow_bias=bias if shadows else None)


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _scalar(x) -> float:
    return float(np.asarray(x, np.float64).reshape(-1)[0])


def _shader(b, t, p):
    o = t.options
    T = t.name
    B = b.upper(T, "bias")
    b.vec(T, "albedo", "Filament baseColor (dielectric diffuse albedo), linear RGB (0..1)")
    b.vec(T, "subsurface_color", "Filament subsurfaceColor, linear RGB (0..1)")
    b.const("float", b.upper(T, "subsurface_power"), _scalar(p.subsurface_power),
            "Filament subsurfacePower p")
    b.const("float", B, o["bias"], "shadow-map / depth-map bias, mm")
    if o["thickness"] == "map":
        b.need("depth")
        R = b.upper(T, "thickness_range")
        b.const("float", R, _scalar(p.thickness_range), "t = saturate(depth-map thickness / range), mm")
        thick = f"$saturate(dt_depth_thickness(s.position, {B}) / {R})"
    else:
        b.const("float", b.upper(T, "thickness"), _scalar(p.thickness), "Filament thickness t (0..1)")
        thick = b.upper(T, "thickness")
    vis = b.visibility(o["shadows"], B)
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // Filament subsurface model (shading_model_subsurface.fs), Lambert diffuse, no specular:
    // E [baseColor NoL V + subsurfaceColor mix(back, 1, fwd) (1 - t)] / pi
    float nl = dot(s.normal, inc.wi);
    float NoL = $saturate(nl);
    float t = ${thick};
    float P = ${P};
    float fwd = exp2($saturate(dot(s.view, -inc.wi)) * P - P);
    float back = $saturate(NoL * t + (1.0 - t)) * 0.5;
    float sss = $mix(back, 1.0, fwd) * (1.0 - t);
    $f3 front = ${A} * (NoL * $vis);
    return (front + ${C} * sss) / DT_PI * inc.irradiance;
}
""", T=T, thick=b.r(thick), P=b.upper(T, "subsurface_power"), A=b.upper(T, "albedo"),
        C=b.upper(T, "subsurface_color"), vis=vis))


def _engine(t, p):
    o = t.options
    fields = {
        "baseColor": {"value": rounded(p.albedo), "exact": True,
                      "note": "linear RGB, metallic = 0; Filament's diffuse is Lambert (brdf.fs "
                              "BRDF_DIFFUSE = DIFFUSE_LAMBERT)"},
        "subsurfaceColor": {"value": rounded(p.subsurface_color), "exact": True},
        "subsurfacePower": {"value": round(_scalar(p.subsurface_power), 9), "exact": True},
    }
    missing = []
    if o["thickness"] == "map":
        rng = _scalar(p.thickness_range)
        fields["thickness"] = {
            "value": None, "exact": False, "range_mm": round(rng, 9),
            "per_fragment": f"saturate(shadow-map thickness in mm / {rng:.6g})",
            "error": "exact where the material computes thickness this way; a baked (light-"
                     "independent) thickness texture differs wherever the light direction changes "
                     "the distance through the object"}
        missing.append("filament: thickness from the light's depth map has no Filament material "
                       "input; compute saturate(d / range) in the material's fragment code (a "
                       "baked thickness texture only approximates it)")
    else:
        fields["thickness"] = {"value": round(_scalar(p.thickness), 9), "exact": True}
    block = {"shadingModel": field("subsurface", True), "baseColor": field(p.albedo, True),
             "metallic": field(0.0, True),
             "subsurfaceColor": field(p.subsurface_color, True),
             "subsurfacePower": field(_scalar(p.subsurface_power), True)}
    if o["thickness"] == "map":
        block["thickness"] = field(None, False, err=fields["thickness"]["error"],
                                   note=fields["thickness"]["per_fragment"])
    else:
        block["thickness"] = field(_scalar(p.thickness), True)
    other = ("Filament's subsurface lobes (exp2 forward lobe, wrapped back term) are Filament's "
             "own shading model; this engine has no setting that takes them")
    engines = {"filament_material": engine_block(
        "filament_material", block, derived="fitted Filament subsurface model",
        notes=["Filament shadows only the front (Lambert) term, as fitted; specular "
               "(roughness, reflectance) is the scene's boundary, not fitted"])}
    engines |= {e: other for e in ("unreal_subsurface_profile", "unreal_separable_profile",
                                   "unreal_substrate_slab", "unity_hdrp_diffusion_profile",
                                   "godot4_base_material", "gltf")}
    return ({"filament": {"shadingModel": "subsurface", **fields,
                          "shadows": "Filament shadows only the front (Lambert) term, as fitted",
                          "specular": "not fitted: roughness/reflectance are the material's own "
                                      "(the fit used the scene's boundary lobe or none)"},
             "engines": engines}, missing)


def _gl(t) -> GLNeeds:
    o = t.options
    return GLNeeds(depth_map=o["thickness"] == "map", shadow_ties=o["shadows"])


def _from_lambert(term: Term, parent: Term, p) -> FilamentParams | FilamentMapParams:
    """A black subsurfaceColor: the subsurface lobes are multiplied by 0, leaving the front term
    baseColor/π · saturate(n·l) · V, Lambert's (same albedo, same shadow); power and thickness
    (or the thickness range) are Filament's defaults (the range: the default thickness scale)."""
    albedo = jnp.asarray(p.albedo, jnp.float32)
    power = jnp.full((1,), FILAMENT_POWER_DEFAULT, jnp.float32)
    if term.options["thickness"] == "map":
        return FilamentMapParams(albedo, jnp.zeros(3, jnp.float32), power,
                                 jnp.full((1,), T_MAX_DEFAULT, jnp.float32))
    return FilamentParams(albedo, jnp.zeros(3, jnp.float32), power,
                          jnp.full((1,), FILAMENT_THICKNESS_DEFAULT, jnp.float32))


FILAMENT = TermKind(
    name="filament",
    summary="Filament's subsurface model: Lambert + subsurfaceColor·mix(back, 1, fwd)·(1 − t)/π",
    source="google/filament shaders/src/shading_model_subsurface.fs (subsurfaceColor, "
           "subsurfacePower, thickness)",
    options=(Option("thickness", "constant", "str", choices=THICKNESS_MODES,
                    help="constant (fitted t) | map (t = saturate(depth-map thickness / range))"),
             shadows_option(), BIAS_OPTION),
    build=filament_term, shader=_shader, engine=_engine, gl=_gl,
    nest={"lambert": Nesting(_from_lambert)})
