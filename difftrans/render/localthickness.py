"""Local-thickness translucency (Barré-Brisebois & Bouchard, GDC 2011, "Approximating
Translucency for a Fast, Cheap and Convincing Subsurface Scattering Look"; the Frostbite trick).

Per shaded point with view vector v, light direction l, normal n and the light's attenuated
irradiance E (distance and spot fall-off, no shadow: the light comes through the object):

    L = E/π · (pow(saturate(v · −(l + n·δ)), p) · s + a) · τ

per RGB channel, as in the talk's shader (``vLTLight = vLight + vNormal * fLTDistortion``, not
renormalised; ``fLT = att · (pow(saturate(dot(vEye, −vLTLight)), power) · scale + ambient) ·
thickness``). τ is the baked **local-thickness map** (:attr:`~difftrans.render.buffers.Screen.
local_thickness`, the ``local_thickness`` pass: ambient occlusion of the inverted normals,
inverted, so bright = thin = translucent — the talk's convention). The talk multiplies the result
by the diffuse albedo and the light colour; albedo appears only in the products albedo·s and
albedo·a, so it is folded into the fitted scale and ambient (no separate albedo to fit).

Fitted, what an artist tunes: distortion δ (how far the normal bends the back-light lobe), power p
(its sharpness), scale s (its strength) and ambient a (the view-independent share) — per RGB
channel with ``per_channel`` (the default; the albedo folded in), or one value each times a
fitted RGB albedo, the talk's exact form (``per_channel = false``).
The term draws no shadow; add it to a front-lit diffuse term (the ``localthickness`` model
composes Lambert or wrap, which carry the shadowing).

Conventions: E in W/mm²; τ ∈ [0, 1]; output [Hk, Wk, 3] radiance.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .constraints import Positive, Unit
from .diffuse import albedo_guess
from .model import Prior
from .numerics import dot, saturate
from .profiles import rounded
from .term import GLNeeds, Option, Param, Term, TermKind

__all__ = ["LocalThicknessParams", "LocalThicknessTalk", "localthickness_term", "lobe",
           "LOCALTHICKNESS"]

#: below this the lobe's base counts as zero (pow(0, p) = 0; keeps d/dp finite)
_BASE_EPS = 1e-12


class LocalThicknessParams(NamedTuple):
    distortion: jax.Array  # [3] δ in (0, 1)
    power: jax.Array  # [3] p > 0.1
    scale: jax.Array  # [3] s >= 0 (albedo folded in)
    ambient: jax.Array  # [3] a >= 0 (albedo folded in)


class LocalThicknessTalk(NamedTuple):
    distortion: jax.Array  # [1] δ in (0, 1)
    power: jax.Array  # [1] p > 0.1
    scale: jax.Array  # [1] s >= 0
    ambient: jax.Array  # [1] a >= 0
    albedo: jax.Array  # [3] diffuse albedo in (0, 1)


def lobe(view, wi, normal, distortion, power):
    """pow(saturate(v · −(l + n δ)), p) [..., 3] (view, wi, normal [..., 3]; δ, p [3])."""
    x = saturate(-dot(view, wi) - distortion * dot(view, normal))
    ok = x > _BASE_EPS
    # the double where: log(0) would make d/dp = x^p log x a NaN at x = 0
    return jnp.where(ok, jnp.exp(power * jnp.log(jnp.where(ok, x, 1.0))), 0.0)


def _init(prior: Prior, per_channel: bool):
    # a thin sheet (τ → 1) lit from straight behind passes about its diffuse albedo: scale = A;
    # a broad lobe (power 2, the talk's distortion 0.2) and a small view-independent share
    a = np.asarray(albedo_guess(prior), np.float64)
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    if per_channel:
        return LocalThicknessParams(f(np.full(3, 0.2)), f(np.full(3, 2.0)), f(a), f(0.02 * a))
    return LocalThicknessTalk(f([0.2]), f([2.0]), f([1.0]), f([0.02]), f(a))


def localthickness_term(per_channel: bool = True, name: str = "localthickness") -> Term:
    """The Frostbite local-thickness term (see the module docstring).

    Args:
        per_channel: distortion, power, scale and ambient per RGB channel (albedo folded in);
            False: one value each times a fitted RGB albedo (the talk's form).
    """
    n = 3 if per_channel else 1
    fold = " (diffuse albedo folded in)" if per_channel else ""
    fields = (
        Param((n,), Unit(), "unitless", "distortion: the normal's share of the back-light vector"),
        Param((n,), Positive(floor=0.1), "unitless", "power: sharpness of the view-dependent lobe"),
        Param((n,), Positive(), "unitless", "scale: strength of the lobe" + fold),
        Param((n,), Positive(), "unitless", "ambient: view-independent translucency" + fold))
    if per_channel:
        cons = LocalThicknessParams(*fields)
    else:
        albedo = Param((3,), Unit(), "unitless",
                       "diffuse albedo, linear RGB (the talk's cDiffuseAlbedo)")
        cons = LocalThicknessTalk(*fields, albedo)

    def render(p, buffers, light, sh, aux=None):
        s = buffers.screen
        f = lobe(s.view, sh.wi, s.normal, p.distortion, p.power) * p.scale + p.ambient
        if not per_channel:
            f = f * p.albedo
        return sh.mask * f * s.local_thickness[..., None] * sh.irradiance / jnp.pi

    return Term(spec=LOCALTHICKNESS, name=name, params=cons,
                init=lambda prior: _init(prior, per_channel), render=render,
                passes=frozenset({"local_thickness"}), options={"per_channel": per_channel})


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _vec3(b, t, p, fld: str, comment: str):
    """A fitted field as an f3 constant (a one-value field repeated per channel)."""
    v = np.broadcast_to(np.asarray(getattr(p, fld), np.float64).reshape(-1), (3,))
    b.const("f3", b.upper(t.name, fld), v, comment)


def _shader(b, t, p):
    T = t.name
    _vec3(b, t, p, "distortion", "distortion: the normal's share of the back-light vector")
    _vec3(b, t, p, "power", "power: sharpness of the view-dependent back-light lobe")
    _vec3(b, t, p, "scale", "scale: lobe strength")
    _vec3(b, t, p, "ambient", "ambient: view-independent translucency")
    albedo = ""
    if not t.options["per_channel"]:
        b.vec(T, "albedo", "diffuse albedo, linear RGB")
        albedo = " * " + b.upper(T, "albedo")
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // Frostbite local-thickness translucency (Barre-Brisebois & Bouchard 2011):
    // E/pi (pow(saturate(v . -(l + n distortion)), power) scale + ambient) local_thickness
    float vl = dot(s.view, inc.wi);
    float vn = dot(s.view, s.normal);
    $f3 x = $saturate(-$v3(vl) - ${DI} * vn);
    $f3 lobe;
    lobe.x = x.x > 1e-12 ? exp(${PO}.x * log(x.x)) : 0.0;
    lobe.y = x.y > 1e-12 ? exp(${PO}.y * log(x.y)) : 0.0;
    lobe.z = x.z > 1e-12 ? exp(${PO}.z * log(x.z)) : 0.0;
    $f3 f = (lobe * ${SC} + ${AM})${AL};
    return f * (s.local_thickness / DT_PI) * inc.irradiance;
}
""", T=T, DI=b.upper(T, "distortion"), PO=b.upper(T, "power"), SC=b.upper(T, "scale"),
        AM=b.upper(T, "ambient"), AL=albedo))


def _engine(t, p) -> tuple[dict, list[str]]:
    per_channel = t.options["per_channel"]
    albedo = np.ones(3) if per_channel else np.asarray(p.albedo, np.float64)
    scale = np.asarray(p.scale, np.float64) * albedo
    amb = np.asarray(p.ambient, np.float64) * albedo
    power = np.asarray(p.power, np.float64)
    fb = {"distortion": rounded(p.distortion), "power": rounded(power),
          "scale": rounded(p.scale), "ambient": rounded(p.ambient),
          "thickness_map": "the baked local_thickness pass (bright = thin)", "exact": True,
          "note": "the talk's parameters; engines do not ship this model: use the exported shader "
                  "or a custom material function with these values"}
    if per_channel:
        fb["note"] += ("; per channel, with the diffuse albedo folded into scale and ambient "
                       "(divide by the material's albedo for the talk's albedo-multiplied form)")
    else:
        fb["diffuse_albedo"] = rounded(albedo)
    out = {"frostbite_translucency": fb}
    # Godot 4 backlight: diffuse += light (1/pi - n.l/pi) backlight: the view-independent part only
    ratio = amb / np.maximum(scale + amb, 1e-30)
    out["godot4_base_material"] = {
        "backlight_enabled": True,
        "backlight": {"rgb": rounded(amb), "exact": False,
                      "max_rel_error": float(1.0 - ratio.min()),
                      "note": "Godot's backlight is view-independent (1 - n.l)/pi; it carries the "
                              "ambient share times the local-thickness map (bind it as a texture), "
                              "not the view-dependent lobe; error = the lobe's share of the peak"}}
    mean_p = float(power.mean())
    out["unreal_subsurface_shading_model"] = {
        "subsurface_color": rounded(scale / max(float(scale.max()), 1e-30)),
        "opacity": "1 - local_thickness (texture)", "exact": False,
        "note": f"Unreal's MSM_Subsurface uses a fixed lobe pow(saturate(l.-v), 12) and its own "
                f"normal wrap; the fitted power is {mean_p:.3g} (mean), so only the colour maps"}
    missing = ["localthickness: no engine ships the Frostbite local-thickness term with these "
               "parameters; use the exported shader (the mappings above are approximations)"]
    return {"localthickness": out}, missing


def _off(term: Term, prior: Prior):
    """Zero lobe scale and ambient: (lobe·0 + 0)·τ = 0 everywhere; distortion, power (> 0.1) and
    the talk form's albedo keep their initial guesses."""
    p = term.init(prior)
    return p._replace(scale=jnp.zeros_like(p.scale), ambient=jnp.zeros_like(p.ambient))


LOCALTHICKNESS = TermKind(
    name="localthickness",
    summary="local-thickness translucency: E(pow(v·−(l + nδ), p)·s + a)·thickness map",
    source="Barré-Brisebois & Bouchard, GDC 2011 (Frostbite): local-thickness translucency",
    options=(Option("per_channel", True, "bool",
                    help="distortion/power/scale/ambient per RGB channel (albedo folded in)"),),
    build=localthickness_term, shader=_shader, engine=_engine, gl=lambda t: GLNeeds(), off=_off)
