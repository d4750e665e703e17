"""Unity HDRP's transmission (the Diffusion Profile's *Transmission Mode*): the Burley profile
integrated through a slab, T(t) = (A/4)(e^(−tS) + 3e^(−tS/3)), S = 1/d (Christensen & Burley
2015; HDRP ``ComputeTransmittanceDisney``, ``EvaluateTransmittance_Punctual`` and
``EvaluateTransmission`` in Unity-Technologies/Graphics, com.unity.render-pipelines.high-
definition: Material/SubsurfaceScattering, Lighting/SurfaceShading).

Per shaded point p with normal n, light direction l and irradiance E:

* the baked thickness: t_b = lerp(min, max, m), HDRP's *Thickness Remap* [min, max] (mm) of a
  thickness map m ∈ [0, 1] (bright = thick). The map here is the baked local-thickness pass
  (:attr:`~difftrans.render.buffers.Screen.local_thickness`, whose convention is the Frostbite
  talk's, bright = thin), so m = 1 − local_thickness;
* ``mode = "thin"``: T = T(t_b);
* ``mode = "thick"``: the thickness the light's shadow map measures, t_s = max(distance(light, q)
  − depth(proj q), 0) with q = p − shrink·n, can only lower it (HDRP: "make sure it's not less
  than the baked thickness to minimize light leaking"): T = T(t_b)·e^(−max(t_s − t_b, 0)·S/3);
* L = T · saturate((−n·l + w)/(1 + w)²) · E / π with w = cos(π/2 − π/12) (HDRP's 15° wrap of
  the back side, ``TRANSMISSION_WRAP_LIGHT``; McAuley's energy-conserving wrap).

Fitted: A per channel (``tint``: HDRP multiplies the transmitted light by the diffuse albedo and
the profile's *Transmission Tint*; here their product), the *Scattering Distance* d per channel
(mm, World Scale 1 mm per unit) and the *Thickness Remap* [min, max] — what an artist sets on
the profile. The term draws no shadow (thick: HDRP drops the shadow where it measures the
thickness from the shadow map; thin: HDRP shadows the transmitted light like the reflected, which
on a closed mesh would black out every back-lit point, as any shadow map reports the back side as
occluded — a documented deviation), so it is added to a front-lit diffuse term (composed by the
``transmittance`` model with ``form = hdrp``).

Conventions: t, d, remap and shrink in mm; E in W/mm²; output [Hk, Wk, 3] radiance.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError
from . import shadowmap
from .constraints import MonotoneIncreasing, Positive, Unit
from .diffuse import albedo_guess
from .model import SHADOW_BIAS, Prior
from .numerics import saturate
from .profiles import rounded, searchlight_scale
from .term import GLNeeds, Option, Param, Term, TermKind

__all__ = ["HDRPTransmission", "hdrp_term", "burley_transmittance", "burley_fit", "baked_thickness",
           "MODES", "WRAP", "HDRP_TRANSMISSION"]

MODES = ("thick", "thin")
#: HDRP's TRANSMISSION_WRAP_LIGHT = cos(π/2 − π/12) = sin(15°)
WRAP = math.cos(math.pi / 2 - math.pi / 12)
FILTERS = ("bilinear", "nearest")


class HDRPTransmission(NamedTuple):
    tint: jax.Array  # [3] A: albedo × Transmission Tint, in (0, 1)
    d: jax.Array  # [3] Scattering Distance, mm
    remap: jax.Array  # [2] Thickness Remap (min, max), mm, min <= max


def burley_transmittance(amplitude, d, t):
    """T(t) [..., 3] = (A/4)(e^(−t/d) + 3e^(−t/3d)) for t [...] mm."""
    tt = t[..., None]
    return 0.25 * amplitude * (jnp.exp(-tt / d) + 3.0 * jnp.exp(-tt / (3.0 * d)))


def baked_thickness(remap, local_thickness):
    """t_b [...] = lerp(min, max, 1 − local_thickness) mm (HDRP's map is bright = thick)."""
    return remap[0] + (remap[1] - remap[0]) * (1.0 - local_thickness)


def _init(prior: Prior) -> HDRPTransmission:
    d = np.maximum(prior.burley_d, 1e-2)
    return HDRPTransmission(albedo_guess(prior), jnp.asarray(d, jnp.float32),
                            # inside the remap's constraint (min > 0), thin to thick parts
                            jnp.asarray([0.05 * prior.radius, prior.radius], jnp.float32))


def hdrp_term(mode: str = "thick", shrink: float = SHADOW_BIAS, filtering: str = "bilinear",
              name: str = "hdrp_transmission") -> Term:
    """HDRP transmission (see the module docstring).

    Args:
        mode: ``thick`` (baked thickness lowered by the shadow map's, as HDRP's thick-object
            mode) or ``thin`` (the baked thickness map alone).
        shrink: thick mode: the depth-map lookup point moves this far into the surface, mm.
        filtering: thick mode: ``bilinear`` or ``nearest`` depth-map taps.
    """
    if mode not in MODES:
        raise FieldError("mode", f"use one of {', '.join(MODES)}, got {mode!r}.")
    if filtering not in FILTERS:
        raise FieldError("filtering", f"use 'bilinear' or 'nearest', got {filtering!r}.")
    thick = mode == "thick"
    cons = HDRPTransmission(
        Param((3,), Unit(), "unitless", "A = albedo x Transmission Tint: T(0)"),
        Param((3,), Positive(floor=1e-3), "mm", "Scattering Distance d (Burley shape S = 1/d)"),
        Param((2,), MonotoneIncreasing(), "mm",
              "Thickness Remap [min, max]: t = lerp(min, max, thickness map)"))

    def render(p, buffers, light, sh, aux=None):
        s = buffers.screen
        tb = baked_thickness(p.remap, s.local_thickness)
        trans = burley_transmittance(p.tint, p.d, tb)
        if thick:
            q = s.position - shrink * s.normal
            z = shadowmap.sample_depth(light.depth_map, q, filtering)
            ts = jnp.maximum(shadowmap.light_distance(light.depth_map, q) - z, 0.0)
            trans = trans * jnp.exp(-jnp.maximum(ts - tb, 0.0)[..., None] / (3.0 * p.d))
        back = saturate((WRAP - sh.n_dot_l) / (1.0 + WRAP) ** 2)
        return sh.mask * trans * back * sh.irradiance / jnp.pi

    return Term(spec=HDRP_TRANSMISSION, name=name, params=cons, init=_init, render=render,
                passes=frozenset({"local_thickness"} | ({"depth_map"} if thick else set())),
                options={"mode": mode, "shrink": float(shrink) if thick else 0.0,
                         "filtering": filtering if thick else "bilinear"})


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _shader(b, t, p):
    o = t.options
    T = t.name
    b.vec(T, "tint", "A = albedo x Transmission Tint (T at zero thickness)")
    b.vec(T, "d", "Scattering Distance d per channel, mm (S = 1/d)")
    r = np.asarray(p.remap, np.float64).reshape(-1)
    b.const("float", b.upper(T, "remap_min"), r[0], "Thickness Remap min, mm")
    b.const("float", b.upper(T, "remap_max"), r[1], "Thickness Remap max, mm")
    b.const("float", b.upper(T, "wrap"), WRAP, "HDRP TRANSMISSION_WRAP_LIGHT = cos(pi/2 - pi/12)")
    thick = ""
    if o["mode"] == "thick":
        b.need("depth")
        b.const("float", b.upper(T, "shrink"), o["shrink"],
                "depth-map lookup moved into the surface, mm")
        thick = b.r("""\
    // thick object: the shadow map's thickness lowers it, never below the baked one
    $f3 q = s.position - ${S} * s.normal;
    float z = dt_depth_${filter}(dt_depth_project(q));
    float ts = max(dt_depth_distance(q) - z, 0.0);
    trans = trans * exp(-$v3(max(ts - tb, 0.0)) / (3.0 * ${D}));
""", S=b.upper(T, "shrink"), D=b.upper(T, "d"), filter=o["filtering"])
        b.depth_filter = o["filtering"]
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // HDRP transmission (${mode}): t_b = lerp(min, max, 1 - local_thickness);
    // T = (A/4)(exp(-t/d) + 3 exp(-t/3d)); L = T saturate((-n.l + w) / (1 + w)^2) E / pi
    float tb = ${RMIN} + (${RMAX} - ${RMIN}) * (1.0 - s.local_thickness);
    $f3 trans = 0.25 * ${A} * (exp(-$v3(tb) / ${D}) + 3.0 * exp(-$v3(tb) / (3.0 * ${D})));
${thick}    float nl = dot(s.normal, inc.wi);
    float back = $saturate((${WR} - nl) / ((1.0 + ${WR}) * (1.0 + ${WR})));
    return trans * (back / DT_PI) * inc.irradiance;
}
""", T=T, mode=o["mode"], RMIN=b.upper(T, "remap_min"), RMAX=b.upper(T, "remap_max"),
        A=b.upper(T, "tint"), D=b.upper(T, "d"), WR=b.upper(T, "wrap"), thick=thick))


def burley_fit(ts, curve) -> tuple[np.ndarray, np.ndarray, float]:
    """Per channel, the Burley (d, A) whose (A/4)(e^(−t/d) + 3e^(−t/3d)) best fits ``curve``
    [N, 3] at thicknesses ``ts`` [N] mm (least squares; d on a log grid, A in closed form), and
    the largest |difference| over the largest value of ``curve``."""
    ts = np.asarray(ts, np.float64)
    curve = np.asarray(curve, np.float64)
    grid = np.geomspace(1e-3, 1e3, 601)
    # [N, G]: the unit-amplitude curve of every grid d at every thickness
    basis = 0.25 * (np.exp(-ts[:, None] / grid) + 3.0 * np.exp(-ts[:, None] / (3.0 * grid)))
    den = np.maximum((basis ** 2).sum(0), 1e-300)
    d, a = np.zeros(3), np.zeros(3)
    fit = np.zeros_like(curve)
    for c in range(3):
        amp = np.maximum(basis.T @ curve[:, c] / den, 0.0)
        res = ((basis * amp - curve[:, c:c + 1]) ** 2).sum(0)
        k = int(np.argmin(res))
        d[c], a[c] = grid[k], amp[k]
        fit[:, c] = a[c] * basis[:, k]
    err = float(np.abs(fit - curve).max() / max(float(np.abs(curve).max()), 1e-30))
    return d, a, err


def _godot_fit(ts, curve):
    """Godot 4's non-skin transmittance exp(−(8.25 t / depth)²) · colour fitted to ``curve``:
    (depth mm, colour [3], max relative error)."""
    best = None
    for depth in np.geomspace(1e-2, 1e4, 801):
        g = np.exp(-(8.25 * ts / depth) ** 2)
        col = np.maximum(g @ curve / max(float(g @ g), 1e-300), 0.0)
        err = float(np.abs(np.outer(g, col) - curve).max())
        if best is None or err < best[2]:
            best = (float(depth), col, err)
    return best[0], best[1], best[2] / max(float(np.abs(curve).max()), 1e-30)


def _engine(t, p) -> tuple[dict, list[str]]:
    o = t.options
    tint = np.asarray(p.tint, np.float64)
    d = np.asarray(p.d, np.float64)
    r = np.asarray(p.remap, np.float64).reshape(-1)
    mfp = d * searchlight_scale(tint)
    hd = {"scattering_distance_mm": rounded(d),
          "scattering_color": rounded(d / max(d.max(), 1e-30)),
          "multiplier_mm": float(d.max()), "world_scale": 0.001,
          "transmission_mode": "thick object" if o["mode"] == "thick" else "thin object",
          "transmission_tint_times_albedo": rounded(tint), "thickness_remap_mm": rounded(r),
          "thickness_map": "1 - local_thickness (the baked pass; HDRP's map is bright = thick)",
          "exact": True,
          "note": "HDRP multiplies the transmitted light by the diffuse albedo: Transmission "
                  "Tint = this value / the material's albedo; World Scale 0.001 = 1 unit per mm"}
    out = {"hdrp": {"mode": o["mode"], "shrink_mm": o["shrink"], "wrap": WRAP},
           "unity_hdrp_diffusion_profile": hd}
    ue = {"transmission_tint_color": rounded(tint), "extinction_scale": 1.0,
          "surface_albedo": rounded(tint), "mean_free_path_mm": rounded(mfp),
          "mean_free_path_color": rounded(mfp / max(mfp.max(), 1e-30)),
          "mean_free_path_distance_cm": float(mfp.max() / 10.0), "world_unit_scale": 0.1,
          "exact": False,
          "assumes": "Unreal's Burley profile of the mean free path d*s(A) (searchlight scaling, "
                     "tint as albedo) evaluates the same transmission curve; ExtinctionScale 1 "
                     "keeps the fitted fall-off; not verified against the engine's tables"}
    out["unreal_subsurface_profile"] = ue
    out["unreal_substrate_slab"] = {
        "diffuse_albedo": rounded(tint), "sss_mfp_cm": rounded(mfp / 10.0), "sss_mfp_scale": 1.0,
        "thickness_cm": float(r[1] / 10.0), "sub_surface_type": "DiffusionProfile", "exact": False,
        "note": "Substrate's slab thickness is one number: the remap's max (the thickest baked "
                "value); the per-pixel thickness map does not map"}
    ts = np.linspace(0.0, max(float(r[1]), 6.0 * float(d.max())), 257)
    curve = 0.25 * tint * (np.exp(-ts[:, None] / d) + 3.0 * np.exp(-ts[:, None] / (3.0 * d)))
    depth, col, err = _godot_fit(ts, curve)
    out["godot4_base_material"] = {
        "subsurf_scatter_enabled": True, "subsurf_scatter_skin_mode": False,
        "subsurf_scatter_transmittance_enabled": True,
        "subsurf_scatter_transmittance_color": {
            "rgba": rounded(np.append(col / max(col.max(), 1e-30), col.max())),
            "exact": False, "max_rel_error": err},
        "subsurf_scatter_transmittance_depth": {"value": depth / 1000.0, "unit": "m (1 unit = 1 m)",
                                                "exact": False, "max_rel_error": err},
        "subsurf_scatter_transmittance_boost": {
            "value": WRAP, "exact": False, "max_rel_error": WRAP / (1.0 + WRAP),
            "note": "Godot clamp(boost - n.l, 0, 1) vs HDRP saturate((w - n.l)/(1 + w)^2): the "
                    "same ramp up to the colour scale 1/(1 + w)^2 (folded into a), except where "
                    "Godot's clamp at 1 cuts in (-n.l > 1 - w)"},
        "fit": "exp(-(8.25 t / depth)^2) * colour least-squares fitted to T(t) over 0..span mm; "
               "error = max |difference| / max T"}
    missing = ["hdrp_transmission: HDRP's thick mode does not measure thickness for directional "
               "lights (it uses the baked value there); this fit used the shadow map for every "
               "light"
               if o["mode"] == "thick" else
               "hdrp_transmission: thin mode's thickness map is the baked local-thickness pass "
               "(export it as a texture, inverted: HDRP's map is bright = thick)"]
    return {"hdrp_transmission": out}, missing


def _gl(t) -> GLNeeds:
    thick = t.options["mode"] == "thick"
    nearest = thick and t.options["filtering"] == "nearest"
    return GLNeeds(depth_map=thick, nearest_depth_ties=nearest)


def _off(term: Term, prior: Prior) -> HDRPTransmission:
    """A zero tint A = T(0): T(t) = (A/4)(…) is 0 at every thickness; d and the remap keep their
    initial guesses (d must stay > 0)."""
    p = term.init(prior)
    return p._replace(tint=jnp.zeros_like(p.tint))


HDRP_TRANSMISSION = TermKind(
    name="hdrp_transmission",
    summary="HDRP transmission (A/4)(e^(−t/d) + 3e^(−t/3d)): thick (shadow map) or thin "
            "(baked map)",
    source="Unity HDRP ComputeTransmittanceDisney / EvaluateTransmittance_Punctual; "
           "Christensen & Burley 2015",
    options=(
        Option("mode", "thick", "str", choices=MODES,
               help="thick: shadow-map thickness over the baked one | thin: the baked map"),
        Option("shrink", SHADOW_BIAS, "float", lo=0.0, hi=100.0,
               help="lookup point moved into the surface, mm"),
        Option("filtering", "bilinear", "str", choices=FILTERS, help="depth-map taps"),
    ),
    build=hdrp_term, shader=_shader, engine=_engine, gl=_gl, off=_off)
