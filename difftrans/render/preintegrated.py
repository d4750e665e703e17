"""Pre-integrated skin shading (Penner & Borshukov, GPU Pro 2, 2011).

The diffusion profile R is integrated once around rings of radius r = 1/κ into a 2D lookup table
over (n·l, curvature κ):

    D(θ, r) = ∫ max(cos(θ + x), 0) R(2r sin(x/2)) dx / ∫ R(2r sin(x/2)) dx,  x ∈ (−π, π],

and shading reads L = (albedo/π) · E · D(n·l, κ) per channel. R here is the 2D radial profile
*integrated across the ring's line* (a curved cylinder's irradiance does not vary along its
axis): for Gaussians that is a 1D Gaussian of the same variance, for Burley
[K0(s/d) + K0(s/3d)]/(4πd). The bare 2D Burley profile (∝ 1/r) would make the ring integral
diverge logarithmically, so the table would depend on the quadrature instead of d. The table is either computed from a
profile whose parameters are fitted (``lut = "profile"``: Burley d_rgb, or N Gaussians), in JAX so
its gradient flows, or fitted directly as a small grid (``lut = "grid"``). Flat regions (κ → 0)
reduce to Lambert; concave regions (κ < 0) clamp to κ = 0.

The integral is taken in arc length u = r·x over |u| ≤ min(πr, 8 × the profile's width) with
midpoint quadrature, which stays accurate from tiny to huge radii.

Conventions: κ in mm⁻¹ (the ``curvature`` pass), widths in mm, table [K_nl, K_κ, 3].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError, InputError
from .constraints import Positive, Simplex
from .diffuse import ALBEDO, BIAS_OPTION, albedo_guess, shadows_option
from .kernels import burley_line_profile, gaussians_line_profile
from .model import SHADOW_BIAS, Prior, front_visibility
from .profiles import ENGINES, kernel_profile, kernel_profile_blocks
from .ramps import lut2d_lookup
from .tables import table_of
from .term import Axis, GLNeeds, Nesting, Option, Param, Term, TermKind

__all__ = ["BurleyProfileLUT", "GaussiansProfileLUT", "GridLUT", "preintegrated_term",
           "penner_lut", "LUT_KINDS", "PREINTEGRATED"]

LUT_KINDS = ("profile", "grid")


class BurleyProfileLUT(NamedTuple):
    albedo: jax.Array  # [3]
    d: jax.Array  # [3] Burley shape parameter, mm


class GaussiansProfileLUT(NamedTuple):
    albedo: jax.Array  # [3]
    variances: jax.Array  # [N] mm²
    weights: jax.Array  # [N, 3], columns sum to 1


class GridLUT(NamedTuple):
    table: jax.Array  # [K_nl, K_κ, 3] D values (albedo folded in), ≥ 0


def penner_lut(profile_fn, width, n_nl: int = 32, n_k: int = 16, kappa_max: float = 0.5,
               quad: int = 256):
    """The pre-integrated table [n_nl, n_k, 3] for a radial profile.

    Args:
        profile_fn: r [...] (mm) -> R(r) [..., 3].
        width: scalar characteristic width of the profile, mm (sets the integration range).
        n_nl: table texels over n·l ∈ [−1, 1]; n_k over κ ∈ [0, kappa_max] (mm⁻¹).
        quad: quadrature points (even: the midpoint rule never evaluates u = 0).
    """
    nl = jnp.linspace(-1.0, 1.0, n_nl)
    theta = jnp.arccos(nl)  # angle between normal and light
    kappa = jnp.linspace(0.0, kappa_max, n_k)
    r = 1.0 / jnp.maximum(kappa, 1e-4)  # ring radius, mm
    umax = jnp.minimum(jnp.pi * r, 8.0 * width)  # [n_k]
    s = (jnp.arange(quad) + 0.5) / quad * 2.0 - 1.0  # midpoints in (−1, 1)
    u = s[None, :] * umax[:, None]  # [n_k, quad] arc length
    x = u / r[:, None]
    dist = jnp.abs(2.0 * r[:, None] * jnp.sin(x / 2.0))
    w = profile_fn(dist)  # [n_k, quad, 3]
    light = jnp.maximum(jnp.cos(theta[:, None, None] + x[None, :, :]), 0.0)  # [n_nl, n_k, quad]
    num = jnp.einsum("akq,kqc->akc", light, w)
    den = jnp.sum(w, axis=1)[None]  # [1, n_k, 3]
    return num / jnp.maximum(den, 1e-30)


def _guess(prior: Prior, lut: str, kernel: str, n_gauss: int, grid, kappa_max: float):
    albedo = albedo_guess(prior)
    d = np.maximum(np.asarray(prior.burley_d, float), 0.01)
    if lut == "grid":
        table = penner_lut(lambda rr: burley_line_profile(jnp.asarray(d, jnp.float32), rr[..., None]),
                           3.0 * float(d.max()), grid[0], grid[1], kappa_max)
        return GridLUT(jnp.maximum(table * albedo, 1e-4))
    if kernel == "burley":
        return BurleyProfileLUT(albedo, jnp.asarray(d, jnp.float32))
    v = (np.geomspace(0.25, 2.0, n_gauss) * d.mean()) ** 2 if n_gauss > 1 else np.array([d.mean() ** 2])
    return GaussiansProfileLUT(albedo, jnp.asarray(v, jnp.float32),
                               jnp.full((n_gauss, 3), 1.0 / n_gauss, jnp.float32))


_TABLE_VALUE = "pre-integrated diffuse D(n.l, kappa), albedo folded in (radiance = D/pi * E)"


def preintegrated_term(lut: str = "profile", kernel: str = "burley", n_gauss: int = 2,
                       grid: tuple[int, int] = (8, 4), table_size: tuple[int, int] = (32, 16),
                       kappa_max: float = 0.5, shadows: bool = True, bias: float = SHADOW_BIAS,
                       name: str = "preintegrated") -> Term:
    """Penner's pre-integrated diffuse term (profile-computed or directly fitted table)."""
    if lut not in LUT_KINDS:
        raise FieldError("lut", f"use one of {LUT_KINDS}, got {lut!r}.")
    if kernel not in ("burley", "gaussians"):
        raise InputError(f"preintegrated kernel: use 'burley' or 'gaussians', got {kernel!r}.")
    axes = (Axis("n_dot_l", "cosine", -1.0, 1.0), Axis("curvature", "1/mm", 0.0, float(kappa_max)))
    if lut == "grid":
        cons = GridLUT(Param((grid[0], grid[1], 3), Positive(), "unitless", _TABLE_VALUE, axes))
    elif kernel == "burley":
        cons = BurleyProfileLUT(ALBEDO, Param((3,), Positive(floor=1e-3), "mm", "Burley shape parameter d"))
    else:
        cons = GaussiansProfileLUT(ALBEDO, Param((n_gauss,), Positive(floor=1e-6), "mm^2", "Gaussian variances"),
                                   Param((n_gauss, 3), Simplex(), "unitless",
                                         "per-channel mixture weights (columns sum to 1)"))

    def table_of_params(p):
        if lut == "grid":
            return p.table
        if kernel == "burley":
            # the slow component decays as e^(−s/3d): its scale 3d sets the integration range
            tab = penner_lut(lambda rr: burley_line_profile(p.d, rr[..., None]), 3.0 * jnp.max(p.d),
                             table_size[0], table_size[1], kappa_max)
        else:
            tab = penner_lut(lambda rr: gaussians_line_profile(p.variances, p.weights, rr),
                             jnp.sqrt(jnp.max(p.variances)), table_size[0], table_size[1], kappa_max)
        return tab * p.albedo

    def render(p, buffers, light, sh, aux=None):
        tab = table_of_params(p) if aux is None else aux
        kappa = jnp.clip(buffers.screen.curvature, 0.0, kappa_max)
        d = lut2d_lookup(tab, sh.n_dot_l[..., 0], kappa, (-1.0, 1.0), (0.0, kappa_max))
        vis = front_visibility(buffers, light, bias, sh.n_dot_l) if shadows else 1.0
        return sh.mask * d / jnp.pi * sh.irradiance * vis

    passes = {"curvature"} | ({"shadow_map"} if shadows else set())
    return Term(spec=PREINTEGRATED, name=name, params=cons,
                init=lambda prior: _guess(prior, lut, kernel, n_gauss, grid, kappa_max),
                render=render, prepare=lambda p, buffers: table_of_params(p),
                passes=frozenset(passes), linear=lut == "grid",
                options={"lut": lut, "kernel": kernel if lut == "profile" else "",
                         "n_gauss": n_gauss if (lut == "profile" and kernel == "gaussians") else 0,
                         "grid": list(grid) if lut == "grid" else [], "table_size": list(table_size),
                         "kappa_max": kappa_max, "shadows": shadows, "bias": bias},
                shadow_bias=bias if shadows else None)


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _tables(t, p):
    o = t.options
    axes = (Axis("n_dot_l", "cosine", -1.0, 1.0), Axis("curvature", "1/mm", 0.0, float(o["kappa_max"])))
    if o["lut"] == "grid":
        return [table_of(f"{t.name}_table", f"{t.name}.table", p.table, axes, _TABLE_VALUE + ", unitless")]
    table = np.asarray(t.prepare(p, None), np.float32)
    note = (f"penner_lut of the fitted {o['kernel']} profile "
            f"({'d' if o['kernel'] == 'burley' else 'variances, weights'}) times albedo, "
            f"{table.shape[0]}x{table.shape[1]} texels, exactly as the JAX model's prepare")
    return [table_of(f"{t.name}_table", f"{t.name}.table", table, axes, _TABLE_VALUE + ", unitless",
                     "computed", note)]


def _shader(b, t, p):
    o = t.options
    T = t.name
    if o["lut"] == "profile":
        b.vec(T, "albedo", "diffuse albedo, linear RGB (informational: folded into the table)")
        if o["kernel"] == "burley":
            b.vec(T, "d", "Burley shape parameter d, mm (informational: the table was integrated from it)")
        else:
            b.notes.append(f"{T}: the table was integrated from {len(p.variances)} Gaussians "
                           "(variances mm^2, per-channel weights; see engine.json)")
    K = b.upper(T, "kappa_max")
    b.const("float", K, o["kappa_max"], "curvature the table spans (0 .. kappa_max), 1/mm")
    b.const("float", b.upper(T, "bias"), o["bias"], "shadow-map depth bias, mm")
    vis = b.visibility(o["shadows"], b.upper(T, "bias"), front=True)
    D = b.lookup(f"{T}.table", "nl", "-1.0", "1.0", v=("kappa", "0.0", K))
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // pre-integrated skin (Penner): D(n.l, kappa) / pi * E * V; concave (kappa < 0) clamps to 0
    float nl = dot(s.normal, inc.wi);
    float kappa = clamp(s.curvature, 0.0, ${K});
    $f3 D = ${D};
    return D / DT_PI * inc.irradiance * $vis;
}
""", T=T, K=K, D=D, vis=vis))


def _engine(t, p):
    o = t.options
    eng = {"preintegrated": {"lut": o["lut"], "kappa_max_per_mm": float(o["kappa_max"]),
                             "table": f"{t.name}_table (textures.json)"}}
    missing = []
    if o["lut"] == "profile":
        eng["subsurface_profile"] = kernel_profile(o["kernel"], p, False)
        eng["engines"] = kernel_profile_blocks(
            o["kernel"], p, False,
            technique="the fitted model is Penner's curvature LUT of this profile; the engine "
                      "renders the same profile by screen-space diffusion, which differs on "
                      "curvature and shadow edges (not quantified here)") | {
            "filament_material": "Filament has no diffusion profile or pre-integrated skin LUT",
            "godot4_base_material": "Godot's SSS kernel is fixed (no profile input)"}
    else:
        eng["engines"] = dict.fromkeys(ENGINES, "a directly fitted (n.l, curvature) table; no "
                                                "engine parameter takes it")
        missing.append("preintegrated (grid): the table was fitted directly, not from a profile; "
                       "only the table maps (no diffusion-profile parameters)")
    missing.append("preintegrated: engines' built-in pre-integrated skin (e.g. Unreal's "
                   "Preintegrated Skin model) uses its own fixed LUT; bind the exported table "
                   "with the exported shader instead")
    return eng, missing


#: the narrowest profiles of the constraints (mm, mm²): the table of a term nested from Lambert
NEST_D = 1e-3
NEST_VARIANCE = 1e-6


def _from_lambert(term: Term, parent: Term, p) -> GridLUT | BurleyProfileLUT | GaussiansProfileLUT:
    """A table D = max(n·l, 0) at every curvature, times the albedo, is Lambert (the lit-side
    shadow equals Lambert's where D > 0): the grid holds it at its texels; a profile of vanishing
    width (Burley d, Gaussian variances at their floors; the Gaussians spread ×4 so they can
    part) integrates to it up to arcs of ≤ 24 µm."""
    o = term.options
    albedo = jnp.asarray(p.albedo, jnp.float32)
    if o["lut"] == "grid":
        k_nl, k_k = o["grid"]
        nl = jnp.maximum(jnp.linspace(-1.0, 1.0, k_nl), 0.0)[:, None, None]
        return GridLUT(jnp.broadcast_to(nl * albedo, (k_nl, k_k, 3)))
    if o["kernel"] == "burley":
        return BurleyProfileLUT(albedo, jnp.full((3,), NEST_D, jnp.float32))
    n = o["n_gauss"]
    return GaussiansProfileLUT(albedo, jnp.asarray(NEST_VARIANCE * np.geomspace(1.0, 4.0, n), jnp.float32),
                               jnp.full((n, 3), 1.0 / n, jnp.float32))


PREINTEGRATED = TermKind(
    name="preintegrated", summary="pre-integrated skin: a LUT over (n·l, curvature) from a profile",
    source="Penner & Borshukov, GPU Pro 2 (2011)",
    options=(
        Option("lut", "profile", "str", choices=LUT_KINDS, help="table from a profile, or a fitted grid"),
        Option("kernel", "burley", "str", choices=("burley", "gaussians"), help="profile of 'profile'"),
        Option("n_gauss", 2, "int", lo=1, hi=8, help="Gaussians of the 'gaussians' profile"),
        Option("grid", (8, 4), "int_pair", lo=2, hi=64, help="fitted grid texels (n·l, curvature)"),
        Option("table_size", (32, 16), "int_pair", lo=2, hi=256, help="computed table texels"),
        Option("kappa_max", 0.5, "float", lo=1e-6, hi=1e3, prior=lambda prior: 5.0 / prior.radius,
               help="curvature the table spans, 1/mm"),
        shadows_option(), BIAS_OPTION,
    ),
    build=preintegrated_term, tables=_tables, shader=_shader, engine=_engine,
    gl=lambda t: GLNeeds(shadow_ties=t.options["shadows"]),
    nest={"lambert": Nesting(_from_lambert, exact=False, note=(
        "the table is sampled bilinearly in n.l: exact only with a texel at n.l = 0 (an odd "
        "count) and, for a profile, up to its vanishing width; otherwise off within the texel "
        "interval around the terminator"))})
