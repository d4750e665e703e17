"""Marched single scattering: the refracted view ray sampled N times, each sample lit through the
light's depth map (Hanrahan & Krueger 1993's single-scattering term as Green, GPU Gems ch. 16,
and the seed talk describe it: "more sophisticated single scattering approximations march along
the refracted ray, taking multiple samples"; a single depth-map sample "doesn't simulate
diffusion").

Per shaded point p (unit normal n, unit view vector v towards the camera, the scene's boundary
index η): the view ray refracts into the medium, t = refract(−v, n, 1/η) (Snell; ``refract =
false`` marches straight on, t = −v, as through an index-matched boundary). N midpoint samples
sᵢ = (i + ½)·Δs, Δs = s_end/N, with

    s_end = min(mfp / min_c σt,c,  s_max[,  view-ray thickness])

march to mfp mean free paths of the most penetrating channel, never beyond ``s_max`` and, with
``clip``, never beyond the object's far side along the camera ray (the ``view_thickness`` pass:
Σ back − Σ front depths, as the fog technique renders it; the refracted ray's own chord is not
known to a rasteriser, so this is exact for η = 1 and an approximation otherwise; 0 where the
pass is invalid, an open mesh, so the term draws nothing there). At each sample xᵢ = p + sᵢ t the
light's direction wᵢ and irradiance Eᵢ are evaluated at xᵢ, the light-side path length dᵢ is the
depth-map thickness of xᵢ (distance(light, xᵢ) − depth(proj xᵢ) − bias, ≥ 0, as
:func:`~difftrans.render.shadowmap.depth_thickness`) and

    L = T_out · σs · Δs · Σᵢ Eᵢ · T_in,ᵢ · p_HG(wᵢ · t; g) · exp(−σt (dᵢ + sᵢ))

per RGB channel, with σs = α σt, p_HG(μ; g) = (1 − g²) / (4π (1 + g² − 2gμ)^{3/2}) (μ = wᵢ·t is
the cosine between the light's travel direction −wᵢ and the scattered direction −t; ``phase =
isotropic``: 1/4π, no g), and with ``fresnel`` the dielectric transmittances 1 − F at the light's
entry point (the depth map's entry normal at xᵢ) and at the exit towards the viewer (n·v).
The radiance compression 1/η² across the exit boundary and the refraction of the light at its
entry are left out (as in GPU Gems' approximation): the albedo absorbs the constant.

Fitted (per RGB channel): the extinction σt (1/mm), the single-scattering albedo α ∈ (0, 1) and
the anisotropy g ∈ (−0.95, 0.95) (one value). The term draws no shadow and no diffusion: the
``marched`` model adds it to a front-lit diffuse term (Lambert or wrap, which carry the
shadowing), like depth-map transmission.

Conventions: lengths mm, σt in mm⁻¹, E in W/mm², output [Hk, Wk, 3] radiance; samples live on a
new axis [Hk, Wk, N, ...] (vectorised, no loop: jit/vmap/grad as every term).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError
from . import shadowmap
from .constraints import Bounded, Positive, Unit
from .diffuse import BIAS_OPTION
from .lights import incident
from .model import SHADOW_BIAS, Prior
from .numerics import dot, safe_div, safe_sqrt, saturate
from .profiles import ENGINES, rounded
from .specular import fresnel_transmittance
from .term import GLNeeds, Option, Param, Term, TermKind

__all__ = ["MarchedParams", "MarchedIsotropic", "marched_term", "refract_view", "hg_phase",
           "march_extent", "PHASES", "G_BOUND", "MARCHED"]

PHASES = ("hg", "isotropic")
#: |g| bound of the fitted Henyey–Greenstein anisotropy (keeps 1 + g² − 2gμ ≥ 0.0025)
G_BOUND = 0.95
#: the march's default reach, in mean free paths of the most penetrating channel (exp(−4) ≈ 2 %)
MFP_DEFAULT = 4.0
#: the longest march without a scene prior, mm (with one: the object's diameter)
S_MAX_DEFAULT = 20.0


class MarchedParams(NamedTuple):
    sigma_t: jax.Array  # [3] extinction σt, 1/mm
    albedo: jax.Array  # [3] single-scattering albedo σs/σt in (0, 1)
    g: jax.Array  # [1] Henyey–Greenstein anisotropy in (−0.95, 0.95)


class MarchedIsotropic(NamedTuple):
    sigma_t: jax.Array  # [3] extinction σt, 1/mm
    albedo: jax.Array  # [3] single-scattering albedo σs/σt in (0, 1)


def refract_view(view, normal, eta: float):
    """The refracted direction [..., 3] of the camera ray −v entering a medium of relative index
    η ≥ 1 through a surface of normal n (Snell; unit for unit inputs; n·v clamped to [0, 1], so a
    back-facing interpolated normal counts as grazing). η = 1 gives −v."""
    e = 1.0 / eta
    c = saturate(dot(normal, view))
    cos_t = safe_sqrt(1.0 - e * e * (1.0 - c * c))
    return -e * view + (e * c - cos_t) * normal


def hg_phase(mu, g):
    """Henyey–Greenstein phase function p(μ; g), 1/sr, for the cosine μ between the travel
    directions before and after scattering (∫ p dω = 1; |g| < 1)."""
    base = 1.0 + g * g - 2.0 * g * jnp.clip(mu, -1.0, 1.0)
    return (1.0 - g * g) / (4.0 * jnp.pi * base * jnp.sqrt(base))


def march_extent(sigma_t, mfp: float, s_max: float, far=None):
    """s_end [...] (mm): ``mfp`` mean free paths of the most penetrating channel (σt [3]), at most
    ``s_max`` and, when given, at most ``far`` [...] (the far side)."""
    reach = jnp.minimum(mfp * safe_div(1.0, jnp.min(sigma_t)), s_max)
    return reach if far is None else jnp.minimum(reach, jnp.maximum(far, 0.0))


def _guess(prior: Prior, phase: str):
    m = prior.material
    st = jnp.asarray(np.maximum(m.sigma_t, 1e-2), jnp.float32)
    alb = jnp.asarray(np.clip(m.albedo, 0.02, 0.98), jnp.float32)
    if phase == "isotropic":
        return MarchedIsotropic(st, alb)
    return MarchedParams(st, alb, jnp.asarray([np.clip(m.g, -0.9, 0.9)], jnp.float32))


def marched_term(samples: int = 8, mfp: float = MFP_DEFAULT, s_max: float | None = None,
                 clip: bool = True, phase: str = "hg", fresnel: bool = True, refract: bool = True,
                 bias: float = SHADOW_BIAS, name: str = "marched_ss") -> Term:
    """The marched single-scattering term (see the module docstring).

    Args:
        samples: N samples along the refracted ray (midpoint rule).
        mfp: the march's reach in mean free paths 1/σt of the most penetrating channel.
        s_max: the longest march, mm (None: :data:`S_MAX_DEFAULT`; the model factory sets the
            scene's diameter).
        clip: stop at the object's far side along the camera ray (the view-thickness pass).
        phase: ``hg`` (fitted g) or ``isotropic``.
        fresnel: dielectric transmittance at the light's entry and the exit towards the viewer.
        refract: refract the view ray with the scene's η (False: march straight on).
        bias: depth bias subtracted from the light-side path length, mm.
    """
    if phase not in PHASES:
        raise FieldError("phase", f"use one of {', '.join(PHASES)}, got {phase!r}.")
    if not (isinstance(samples, int) and samples >= 1):
        raise FieldError("samples", f"need a whole number >= 1, got {samples!r}.")
    if not mfp > 0:
        raise FieldError("mfp", f"the march's reach must be > 0 mean free paths, got {mfp!r}.")
    s_max = float(s_max if s_max is not None else S_MAX_DEFAULT)
    if not s_max > 0:
        raise FieldError("s_max", f"the longest march must be > 0 mm, got {s_max!r}.")
    sig = Param((3,), Positive(floor=1e-3), "1/mm", "extinction sigma_t of the marched medium")
    alb = Param((3,), Unit(), "unitless", "single-scattering albedo sigma_s / sigma_t")
    if phase == "hg":
        cons = MarchedParams(sig, alb, Param((1,), Bounded(-G_BOUND, G_BOUND), "unitless",
                                             "Henyey-Greenstein anisotropy g"))
    else:
        cons = MarchedIsotropic(sig, alb)
    passes = {"depth_map"} | ({"view_thickness"} if clip else set())
    frac = (jnp.arange(samples, dtype=jnp.float32) + 0.5) / samples  # [N] midpoints of [0, 1]

    def render(p, buffers, light, sh, aux=None):
        s = buffers.screen
        lm = light.depth_map
        t = refract_view(s.view, s.normal, buffers.eta) if refract else -s.view  # [Hk, Wk, 3]
        far = None
        if clip:
            vt = buffers.view_thickness
            far = vt.thickness * vt.valid
        s_end = march_extent(p.sigma_t, mfp, s_max, far)  # [] or [Hk, Wk]
        s_end = jnp.broadcast_to(s_end, s.mask.shape)
        si = s_end[..., None] * frac  # [Hk, Wk, N]
        x = s.position[..., None, :] + si[..., None] * t[..., None, :]  # [Hk, Wk, N, 3]
        wi, e, _ = incident(light.light, x)
        d_in = shadowmap.depth_thickness(lm, x, bias)  # [Hk, Wk, N]
        mu = dot(wi, t[..., None, :])  # [Hk, Wk, N, 1]
        ph = hg_phase(mu, p.g[0]) if phase == "hg" else 1.0 / (4.0 * jnp.pi)
        w = e * ph  # [Hk, Wk, N, 3]
        if fresnel:
            n_in = shadowmap.entry_normal(lm, x)
            w = w * fresnel_transmittance(jnp.abs(dot(n_in, wi)), buffers.eta)
        w = w * jnp.exp(-p.sigma_t * (d_in + si)[..., None])
        ds = (s_end / samples)[..., None]  # [Hk, Wk, 1]
        out = jnp.sum(w, axis=-2) * (p.albedo * p.sigma_t) * ds
        if fresnel:
            out = out * fresnel_transmittance(saturate(dot(s.normal, s.view)), buffers.eta)
        return sh.mask * out

    return Term(spec=MARCHED, name=name, params=cons, init=lambda prior: _guess(prior, phase),
                render=render, passes=frozenset(passes),
                options={"samples": samples, "mfp": float(mfp), "s_max": s_max, "clip": clip,
                         "phase": phase, "fresnel": fresnel, "refract": refract,
                         "bias": float(bias)})


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _shader(b, t, p):
    o = t.options
    T = t.name
    U = lambda f: b.upper(T, f)  # noqa: E731
    b.need("depth")
    b.vec(T, "sigma_t", "extinction sigma_t, 1/mm")
    b.vec(T, "albedo", "single-scattering albedo sigma_s / sigma_t")
    b.const("int", U("samples"), o["samples"], "samples along the refracted view ray")
    b.const("float", U("mfp"), o["mfp"], "the march's reach, mean free paths of the most "
            "penetrating channel")
    b.const("float", U("s_max"), o["s_max"], "the longest march, mm")
    b.const("float", U("bias"), o["bias"], "depth bias subtracted from the light-side path, mm")
    if o["phase"] == "hg":
        b.const("float", U("g"), float(np.asarray(p.g).reshape(-1)[0]),
                "Henyey-Greenstein anisotropy g")
        phase = (f"float hb = 1.0 + {U('g')} * {U('g')} - 2.0 * {U('g')} * clamp(mu, -1.0, 1.0);\n"
                 f"        float ph = (1.0 - {U('g')} * {U('g')}) / (4.0 * DT_PI * hb * sqrt(hb));")
    else:
        phase = "float ph = 1.0 / (4.0 * DT_PI);"
    if o["refract"]:
        ray = ("    float e = 1.0 / DT_ETA;\n"
               "    float k = 1.0 - e * e * (1.0 - c * c);\n"
               "    float cos_t = k > 1e-12 ? sqrt(k) : 0.0;\n"
               "    $f3 t = -e * s.view + (e * c - cos_t) * s.normal;\n")
    else:
        ray = "    $f3 t = -s.view;\n"
    far = ""
    if o["clip"]:
        far = "    s_end = min(s_end, max(s.view_thickness, 0.0));\n"
        b.notes.append(f"{T}: the march stops at the far side: fill DtSurface.view_thickness with the "
                       "view-ray thickness through the object (sum of back-face minus sum of "
                       "front-face depths, as the fog technique renders it; 0 stops the march).")
    t_in = t_out = ""
    if o["fresnel"]:
        b.need("fresnel", "depth_normal")
        t_in = ("        w = w * (1.0 - dt_fresnel(abs(dot(dt_depth_entry_normal(x), li.wi)), "
                "DT_ETA));\n")
        t_out = "    acc = acc * (1.0 - dt_fresnel(c, DT_ETA));\n"
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // marched single scattering (Hanrahan & Krueger; GPU Gems ch. 16): N midpoint samples along
    // the refracted view ray t; per sample the light at x, its depth-map path d and
    // E T_in p_HG(wi.t) exp(-sigma_t (d + s)); L = T_out sigma_s ds sum
    float c = $saturate(dot(s.normal, s.view));
${ray}    float smin = min(${SIG}.x, min(${SIG}.y, ${SIG}.z));
    float s_end = min(${MFP} * (abs(smin) > 1e-12 ? 1.0 / smin : 0.0), ${SMAX});
${far}    float ds = s_end / $float(${N});
    $f3 acc = $v3(0.0);
    for (int i = 0; i < ${N}; ++i) {
        float si = ($float(i) + 0.5) / $float(${N}) * s_end;
        $f3 x = s.position + si * t;
        DtIncident li = dt_incident(L, x);
        float d = dt_depth_thickness(x, ${B});
        float mu = dot(li.wi, t);
        ${phase}
        $f3 w = li.irradiance * ph;
${t_in}        acc += w * exp(-${SIG} * (d + si));
    }
    acc = acc * (${ALB} * ${SIG}) * ds;
${t_out}    return acc;
}
""", T=T, ray=b.r(ray), far=far, SIG=U("sigma_t"), MFP=U("mfp"), SMAX=U("s_max"), N=U("samples"),
        B=U("bias"), phase=phase, t_in=t_in, t_out=t_out, ALB=U("albedo")))
    b.depth_filter = "bilinear"


def _engine(t, p) -> tuple[dict, list[str]]:
    o = t.options
    st = np.asarray(p.sigma_t, np.float64)
    alb = np.asarray(p.albedo, np.float64)
    info = {"sigma_t_per_mm": rounded(st), "sigma_s_per_mm": rounded(alb * st),
            "single_scattering_albedo": rounded(alb),
            "g": float(np.asarray(p.g).reshape(-1)[0]) if o["phase"] == "hg" else 0.0,
            "phase": o["phase"], "samples": o["samples"], "reach_mfp": o["mfp"],
            "s_max_mm": o["s_max"], "clip_at_view_thickness": o["clip"],
            "fresnel": o["fresnel"], "refract": o["refract"], "bias_mm": o["bias"],
            "note": "a medium for a ray-marched single-scattering pass: use the exported shader "
                    "(dt_term_" + t.name + "), which marches the depth map per pixel and light"}
    reason = ("no engine material marches the refracted view ray through a light's depth map; "
              "the exported shader does (engines' volume settings such as glTF "
              "KHR_materials_volume attenuate without single scattering)")
    missing = [f"{t.name}: marched single scattering has no engine material setting; ship the "
               "exported shader and bind the light's depth map (and its entry normals)"]
    return {"marched_single_scattering": info, "engines": dict.fromkeys(ENGINES, reason)}, missing


def _gl(t) -> GLNeeds:
    return GLNeeds(depth_map=True, depth_normal=bool(t.options["fresnel"]))


def _off(term: Term, prior: Prior):
    """Albedo 0, so σs = 0 and the term adds nothing; σt (> 0) and g keep the initial guess."""
    p = term.init(prior)
    return p._replace(albedo=jnp.zeros_like(p.albedo))


def _s_max_prior(prior) -> float:
    """The scene-scaled default of ``s_max``: the prior's thickness scale (the diameter), mm."""
    return float(prior.thickness_scale)


MARCHED = TermKind(
    name="marched_ss",
    summary="single scattering marched along the refracted view ray: N depth-map samples, "
            "Henyey-Greenstein phase, exp(-sigma_t (d_in + s))",
    source="Hanrahan & Krueger 1993 (single scattering); Green, GPU Gems ch. 16 and GDC 2004 "
           "(the seed talk): march the refracted ray, taking multiple depth-map samples",
    options=(
        Option("samples", 8, "int", lo=1, hi=64, help="samples along the refracted ray"),
        Option("mfp", MFP_DEFAULT, "float", lo=0.1, hi=100.0,
               help="march reach, mean free paths of the most penetrating channel"),
        Option("s_max", S_MAX_DEFAULT, "float", lo=1e-3, hi=1e5, prior=_s_max_prior,
               help="longest march, mm"),
        Option("clip", True, "bool", help="stop at the far side (view-ray thickness)"),
        Option("phase", "hg", "str", choices=PHASES, help="hg: fitted g | isotropic"),
        Option("fresnel", True, "bool", help="entry and exit Fresnel transmittance"),
        Option("refract", True, "bool", help="refract the view ray with the scene's eta"),
        BIAS_OPTION,
    ),
    build=marched_term, shader=_shader, engine=_engine, gl=_gl, off=_off)
