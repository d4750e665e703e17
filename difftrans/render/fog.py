"""Volume fog from view-ray thickness (Green, GDC 2004; Hoffman & Preetham's scattering form).

The thickness t along each camera ray (Σ back − Σ front depths, clamped at opaque surfaces) drives
L = L₀ · F_ex(t) + L_in(t), with L₀ the radiance behind the fog (the backdrop layer, rendered by
Mitsuba without the volume) and the in-scattered light proportional to the light's irradiance E at
the middle of the fog segment. Forms:

* ``physical``: F_ex = exp(−σ t), L_in = E · β · (1 − exp(−σ t)) (single scattering of a uniformly
  lit homogeneous slab; σ extinction mm⁻¹, β in-scatter colour sr⁻¹);
* ``ramp``: F_ex and L_in/E are fitted K-texel ramps over t ∈ [0, t_max] (F_ex non-increasing
  in (0, 1], L_in non-decreasing);
* ``ramp_add``: the seed's simplest form, L = L₀ + E · ramp(t): a colour ramp blended additively.

Pixels whose first hit is not the fog show L₀ unchanged. Zero thickness returns the backdrop.
Conventions: t, t_max in mm; E in W/mm²; images [Hk, Wk, 3].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError, InputError
from .constraints import MonotoneDecreasing, MonotoneIncreasing, Positive
from .lights import incident
from .model import Prior
from .profiles import ENGINES, engine_block, field, rounded
from .ramps import ramp_lookup, ramp_positions
from .term import Axis, Option, Param, Term, TermKind

__all__ = ["PhysicalFog", "RampFog", "AdditiveFog", "fog_term", "clear", "FOG_FORMS", "FOG",
           "FOG_T_MAX_DEFAULT"]

FOG_FORMS = ("physical", "ramp", "ramp_add")
#: view thickness the ramps span without a scene prior, mm
FOG_T_MAX_DEFAULT = 30.0
_LUMA = np.array([0.2126, 0.7152, 0.0722])


class PhysicalFog(NamedTuple):
    sigma: jax.Array  # [3] extinction σ, mm⁻¹
    inscatter: jax.Array  # [3] β, in-scattered radiance per unit irradiance, sr⁻¹


class RampFog(NamedTuple):
    extinction: jax.Array  # [K, 3] F_ex(t_k)
    inscatter: jax.Array  # [K, 3] L_in(t_k)/E


class AdditiveFog(NamedTuple):
    ramp: jax.Array  # [K, 3] added radiance per unit irradiance


def _guess(prior: Prior, form: str, k: int, t_max: float):
    m = prior.material
    sig = np.maximum(m.sigma_t, 1e-4)
    beta = np.clip(m.albedo, 0.0, 1.0) / (4.0 * np.pi)  # isotropic phase function
    if form == "physical":
        return PhysicalFog(jnp.asarray(sig, jnp.float32), jnp.asarray(np.maximum(beta, 1e-4), jnp.float32))
    t = np.asarray(ramp_positions(k, 0.0, t_max))[:, None]
    lin = np.maximum(beta * (1.0 - np.exp(-sig * t)), 1e-5)
    if form == "ramp":
        return RampFog(jnp.asarray(np.clip(np.exp(-sig * t), 1e-4, 0.999), jnp.float32),
                       jnp.asarray(lin, jnp.float32))
    return AdditiveFog(jnp.asarray(lin, jnp.float32))


def clear(term: Term, prior) -> PhysicalFog | RampFog | AdditiveFog:
    """The term's parameters at which the fog is not there: the backdrop passes unchanged and
    nothing is scattered in (a fog scene's baseline, "no fog")."""
    p = term.init(prior)
    if term.options["form"] == "physical":
        return p._replace(sigma=jnp.zeros_like(p.sigma), inscatter=jnp.zeros_like(p.inscatter))
    if term.options["form"] == "ramp":
        return RampFog(jnp.ones_like(p.extinction), jnp.zeros_like(p.inscatter))
    return AdditiveFog(jnp.zeros_like(p.ramp))


def fog_term(form: str = "physical", ramp_size: int = 8, t_max: float | None = None,
             name: str = "fog") -> Term:
    """The volume-fog term (it draws the whole image, backdrop included)."""
    if form not in FOG_FORMS:
        raise InputError(f"fog form: use one of {FOG_FORMS}, got {form!r}.")
    if form != "physical" and ramp_size < 1:
        raise FieldError("ramp_size", f"need >= 1 texel, got {ramp_size}.")
    t_max = float(t_max if t_max is not None else FOG_T_MAX_DEFAULT)
    axis = (Axis("view_thickness", "mm", 0.0, t_max),)
    if form == "physical":
        cons = PhysicalFog(Param((3,), Positive(), "1/mm", "extinction coefficient"),
                           Param((3,), Positive(), "1/sr", "in-scattered radiance per unit irradiance"))
    elif form == "ramp":
        cons = RampFog(Param((ramp_size, 3), MonotoneDecreasing(unit=True), "unitless",
                             "extinction F_ex(t) = share of the backdrop radiance L0 that passes", axis),
                       Param((ramp_size, 3), MonotoneIncreasing(), "1/sr",
                             "in-scattered radiance per unit irradiance L_in/E", axis))
    else:
        cons = AdditiveFog(Param((ramp_size, 3), Positive(), "1/sr",
                                 "added radiance per unit irradiance (L = L0 + E * ramp)", axis))

    def render(p, buffers, light, sh, aux=None):
        vt = buffers.view_thickness
        s = buffers.screen
        t = vt.thickness * vt.valid
        l0 = light.backdrop
        # irradiance at the middle of the fog segment along the view ray
        mid = s.position - s.view * (0.5 * t[..., None])
        _, e, _ = incident(light.light, mid)
        if form == "physical":
            att = jnp.exp(-p.sigma * t[..., None])
            fogged = l0 * att + e * p.inscatter * (1.0 - att)
        elif form == "ramp":
            fogged = l0 * ramp_lookup(p.extinction, t, 0.0, t_max) + e * ramp_lookup(p.inscatter, t, 0.0, t_max)
        else:
            fogged = l0 + e * ramp_lookup(p.ramp, t, 0.0, t_max)
        # no fog on the ray (or an unpaired, invalid one): the backdrop, whatever the ramps' t = 0
        # texels hold (the physical form gives it by itself)
        return jnp.where((sh.mask > 0) & (t[..., None] > 0), fogged, l0)

    return Term(spec=FOG, name=name, params=cons, init=lambda prior: _guess(prior, form, ramp_size, t_max),
                render=render, passes=frozenset({"view_thickness", "backdrop"}),
                options={"form": form, "ramp_size": ramp_size if form != "physical" else 0,
                         "t_max": t_max})


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _shader(b, t, p):
    o = t.options
    T = t.name
    form = o["form"]
    TM = b.upper(T, "t_max")
    b.const("float", TM, o["t_max"], "view thickness the ramps span (0 .. t_max), mm")
    if form == "physical":
        b.vec(T, "sigma", "extinction sigma, 1/mm")
        b.vec(T, "inscatter", "beta: in-scattered radiance per unit irradiance, 1/sr")
        body = (f"    $f3 att = exp(-{b.upper(T, 'sigma')} * t);\n"
                f"    return l0 * att + e * {b.upper(T, 'inscatter')} * ($v3(1.0) - att);\n")
        what = "L0 exp(-sigma t) + E beta (1 - exp(-sigma t))"
    elif form == "ramp":
        fex = b.lookup(f"{T}.extinction", "t", "0.0", TM)
        lin = b.lookup(f"{T}.inscatter", "t", "0.0", TM)
        body = f"    $f3 fex = {fex};\n    $f3 lin = {lin};\n    return l0 * fex + e * lin;\n"
        what = "L0 F_ex(t) + E L_in(t)/E, both ramps over t in [0, t_max]"
    else:
        add = b.lookup(f"{T}.ramp", "t", "0.0", TM)
        body = f"    $f3 add = {add};\n    return l0 + e * add;\n"
        what = "L0 + E ramp(t), the ramp over t in [0, t_max]"
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // volume fog, the whole pixel: $what, E at the middle of the fog segment
    float t = s.view_thickness;
    $f3 l0 = s.backdrop;
    if (!(t > 0.0)) return l0;
    $f3 e = dt_incident(L, s.position - s.view * (0.5 * t)).irradiance;
$body}
""", T=T, body=b.r(body), what=what))


#: fog is a medium over the backdrop, not one of the surface materials of profiles.ENGINES
_NOT_A_SURFACE = dict.fromkeys(ENGINES, "volume fog is a participating medium, not a surface "
                                        "material: see engine.fog (and the glTF export's "
                                        "KHR_materials_volume)")


def _engine(t, p):
    o = t.options
    if o["form"] != "physical":
        return {"engines": _NOT_A_SURFACE}, [
            f"fog ({o['form']}): free-form thickness ramps; no engine fog parameter "
            "takes them (use the exported shader and fog ramp textures)"]
    s = np.asarray(p.sigma, np.float64)
    alb = 4.0 * np.pi * np.asarray(p.inscatter, np.float64)
    fog = {"extinction_per_mm": rounded(s), "extinction_per_m": rounded(s * 1000.0),
           "mean_free_path_mm": rounded(1.0 / np.maximum(s, 1e-30)),
           "mean_free_path_luminance_mm": float(1.0 / max(float(_LUMA @ s), 1e-30)),
           "single_scattering_albedo": rounded(alb), "exact": True,
           "note": "homogeneous medium, isotropic phase: e.g. HDRP Local Volumetric Fog "
                   "(Fog Distance = mean free path in m, Single Scattering Albedo) or "
                   "Unreal Volumetric Fog (Albedo, Extinction Scale)"}
    missing = []
    if np.any(alb > 1.0):
        missing.append("fog: 4*pi*beta exceeds 1 in some channel (the fit folds multiple "
                       "scattering into beta); clamp the engine's albedo to 1")
    missing.append("fog: engines with a scalar fog distance lose the colour of sigma "
                   "(use mean_free_path_luminance_mm)")
    missing.append("fog: glTF: the in-scattered light (beta) has no KHR_materials_volume input "
                   "(KHR_materials_volume_scatter, a draft, would carry it); only the extinction maps")
    gltf = engine_block("gltf", {
        "attenuation_per_mm": field(s, True, unit="1/mm", note="the fitted extinction sigma"),
        "transmission_factor": field(1.0, True, note="KHR_materials_transmission: the backdrop "
                                     "seen through the volume, attenuated by exp(-sigma t)"),
        "diffuse_reflectance": field([0.0, 0.0, 0.0], True, note="no surface: the fog's boundary "
                                     "reflects nothing")},
        derived="physical fog extinction")
    return {"fog": fog, "engines": _NOT_A_SURFACE | {"gltf": gltf}}, missing


FOG = TermKind(
    name="fog", summary="volume fog from summed front/back depths over the backdrop",
    source="Green, GDC 2004 (the seed talk); Hoffman & Preetham's L = L0 Fex + Lin",
    options=(Option("form", "physical", "str", choices=FOG_FORMS, help="fog function"),
             Option("ramp_size", 8, "int", lo=1, hi=256, help="ramp texels"),
             Option("t_max", FOG_T_MAX_DEFAULT, "float", lo=1e-3, hi=1e6,
                    prior=lambda prior: float(prior.thickness_scale),
                    help="view thickness the ramps span, mm")),
    build=fog_term, over_backdrop=True, shader=_shader, engine=_engine)
