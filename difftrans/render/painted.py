"""Fitted painted maps (kind ``painted_maps``, model ``painted``): the depth-map translucency
trick (:mod:`~difftrans.render.depthmap`) with its thickness-to-colour mapping modulated per
texel of the UV atlas by fitted maps, the maps artists paint by hand.

The seed talk (Green, GDC 2004) notes that a uniform-density thickness trick fails where what lies
under the surface differs: "nose & fingers are the same thickness as ears, but ears let more
light through — need to account for what is under the surface — more painting of maps for bone,
flesh, blood". Here the maps are fitted instead of painted. For a shaded point with atlas
coordinates uv (the screen G-buffer's ``uv``) and depth-map thickness t (distance(light, p) −
depth(proj p) − bias, as the parent trick reads it):

    L = (1/π) · E · Σ_l c_l(uv) · T_l(m_l(uv) · t) · [Fresnel]

per RGB channel, over ``layers`` l = 1 (the surface) or l = 1, 2 (surface and interior), with

* m_l(uv) ≥ 0: a **density map** (one value per texel) scaling the thickness the layer's profile
  reads, t_eff = m·t (a bone under the surface: m > 1; a thin, bloodless ear: m < 1);
* c_l(uv) ≥ 0: a **tint map** (RGB per texel) multiplying the layer's transmitted light;
* T_l(t): the layer's own depth-map profile, as depth-map transmission (``ramp``: a fitted colour
  ramp over [0, t_max], optionally non-increasing; ``exp``: A·exp(−σt); ``burley``:
  (A/4)(e^{−t/d} + 3e^{−t/3d})); the interior layer is a second falloff and colour component.

Maps are K × K texels (``map_size``) over the atlas, texel (i, j) centred at uv = ((i + ½)/K,
(j + ½)/K), read with a bilinear filter and clamp-to-edge addressing
(:func:`~difftrans.render.sampling.bilinear`), as a GPU samples a small painted texture at the
shaded point's uv. The leaves are stored with **u on axis 0** ([K_u, K_v] and [K_u, K_v, 3]), as
every table of this project (:mod:`difftrans.render.tables`), so the exported textures round trip.

At maps ≡ 1 (and, with two layers, the interior profile at zero) the kind renders the depth-map
trick exactly; the registry's nesting starts its fit from the fitted ``depthmap`` model
(:mod:`difftrans.render.nesting`).

Regularisation (the term's ``penalty``): the maps' first differences between neighbouring texels
along u and v, as the residual vector √λ·Δ (λ = ``smooth_maps``); its sum of squares Σ λ Δ² is the
discrete Dirichlet energy λ ∫|∇m|² du dv, which does not grow with the map resolution for the same
smooth map, is zero for a constant map and fills texels no pixel reaches with the smooth (harmonic)
continuation of their neighbours. Non-negativity: every map leaf is
:class:`~difftrans.render.constraints.Positive` (box coordinates [0, ∞)).

Export: the tint maps as fitted RGB textures ``<term>_tint`` / ``<term>_interior_tint`` and the
density maps packed into one computed texture ``<term>_density`` (r: surface, g: interior, b: 0;
the model's ``prepare`` computes the same array), written by ``difftrans export --format
textures`` beside the ramps; the shader reads them with four ``texelFetch`` taps (the JAX filter
exactly, under any sampler state). No engine material multiplies its shadow-map thickness by a
texture, so the engine blocks say it needs the exported shader.

Conventions: t and t_max in mm, σ in mm⁻¹, d in mm, E in W/mm², maps unitless, output [Hk, Wk, 3].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError
from . import shadowmap
from .constraints import MonotoneDecreasing, Positive
from .depthmap import (
    T_MAX_DEFAULT,
    TRANSMISSION,
    TRANSMISSION_PROFILES,
    BurleyTransmission,
    ExpTransmission,
    RampTransmission,
    fresnel_shader_lines,
    profile_params,
    transmission_profile,
    transmission_term,
)
from .model import SHADOW_BIAS, Prior
from .nesting import NestError
from .numerics import dot
from .profiles import ENGINES, rounded
from .sampling import bilinear, uv_to_texel
from .specular import fresnel_transmittance
from .tables import table_of
from .term import Axis, GLNeeds, Nesting, Option, Param, Term, TermKind

__all__ = ["painted_term", "params_class", "map_lookup", "map_axes", "map_differences",
           "smoothness_residuals", "LAYERS", "INTERIOR", "MAP_SIZE_DEFAULT", "SMOOTH_DEFAULT",
           "PAINTED"]

#: prefix of the interior layer's fields
INTERIOR = "interior_"
LAYERS = (1, 2)
MAP_SIZE_DEFAULT = 16
#: the smoothness weight λ (not measured: ``difftrans fit --regularise cv`` chooses it)
SMOOTH_DEFAULT = 0.01

_PROFILE_CLASS = {"ramp": RampTransmission, "exp": ExpTransmission, "burley": BurleyTransmission}


def _build_classes() -> dict:
    """One parameter NamedTuple per (profile, layers), created once (a pytree's structure is its
    class) and published in this module under its name (so it pickles)."""
    out = {}
    for profile, cls in _PROFILE_CLASS.items():
        for layers in LAYERS:
            fields = list(cls._fields) + ["density", "tint"]
            if layers == 2:
                fields += [INTERIOR + f for f in fields]
            name = f"Painted{profile.title()}{'Layered' if layers == 2 else ''}"
            nt = NamedTuple(name, [(f, jax.Array) for f in fields])
            nt.__module__ = __name__
            nt.__qualname__ = name
            globals()[name] = nt
            out[(profile, layers)] = nt
    return out


_CLASSES = _build_classes()


def params_class(profile: str, layers: int):
    """The parameter NamedTuple of a ``painted_maps`` term: the profile's fields (``ramp`` |
    ``amplitude``, ``sigma`` | ``amplitude``, ``d``), ``density`` [K, K] and ``tint`` [K, K, 3]
    (u on axis 0); with two layers the same again prefixed ``interior_``."""
    try:
        return _CLASSES[(profile, layers)]
    except KeyError:
        raise FieldError("painted_maps", f"profile must be one of {TRANSMISSION_PROFILES} and layers "
                         f"one of {LAYERS}, got {profile!r}, {layers!r}.") from None


def _prefixes(layers: int) -> tuple[str, ...]:
    return ("",) if layers == 1 else ("", INTERIOR)


def map_lookup(m, uv):
    """Bilinear, clamp-to-edge lookup of a map [K_u, K_v(, C)] (u on axis 0, texel (i, j) at uv
    ((i + ½)/K_u, (j + ½)/K_v)) at atlas coordinates uv [..., 2] -> [...(, C)]."""
    # bilinear() reads (column, row) = (axis 1, axis 0) = (v, u)
    return bilinear(m, uv_to_texel(uv[..., ::-1], m.shape[0], m.shape[1]), mode="clamp")


def map_axes(k: int) -> tuple[Axis, Axis]:
    """The atlas axes of a K-texel map as lookup-table axes: texel k at its centre (k + ½)/K, so
    the texture's coordinate formula (clamp((x − lo)/(hi − lo), 0, 1)·(K − 1) + ½)/K is the uv
    itself (clamped to the edge texels' centres, which clamp-to-edge addressing does anyway)."""
    lo, hi = 0.5 / k, 1.0 - 0.5 / k
    return Axis("atlas_u", "uv", lo, hi), Axis("atlas_v", "uv", lo, hi)


def map_differences(m):
    """The first differences of a map [K_u, K_v(, C)] between neighbours along u and along v,
    flattened and concatenated (u first)."""
    du = m[1:] - m[:-1]
    dv = m[:, 1:] - m[:, :-1]
    return jnp.concatenate([du.reshape(-1), dv.reshape(-1)])


def smoothness_residuals(maps, weight: float):
    """√λ · (the first differences of every map): the residual vector whose sum of squares is the
    maps' smoothness penalty λ Σ Δ² (the term's ``penalty``)."""
    parts = [map_differences(m) for m in maps]
    return jnp.sqrt(jnp.maximum(weight, 0.0)) * jnp.concatenate(parts)


def _layer(p, profile: str, prefix: str):
    """One layer's profile parameters as depth-map transmission's NamedTuple."""
    cls = _PROFILE_CLASS[profile]
    return cls(*(getattr(p, prefix + f) for f in cls._fields))


def _packed_density(p, layers: int):
    """[K_u, K_v, 3]: r the surface layer's density map, g the interior's (0 with one layer), b 0."""
    d = p.density
    zero = jnp.zeros_like(d)
    return jnp.stack([d, p.interior_density if layers == 2 else zero, zero], axis=-1)


def _interior_guess(prior: Prior, profile: str, ramp_size: int, t_max: float):
    """A deeper, dimmer component: the exponential guess at ¼ of T(0) and half the extinction."""
    e = transmission_term("exp").init(prior)
    amp, sig = 0.25 * np.asarray(e.amplitude), 0.5 * np.asarray(e.sigma)
    return profile_params(profile, amp, sig, ramp_size, t_max)


def _profile_params(profile: str, ramp_size: int, t_max: float, monotone: bool, what: str) -> dict:
    if profile == "ramp":
        return {"ramp": Param((ramp_size, 3), MonotoneDecreasing() if monotone else Positive(),
                              "unitless", f"{what} transmittance T(t) at unit density",
                              axes=(Axis("thickness", "mm", 0.0, t_max),))}
    if profile == "exp":
        return {"amplitude": Param((3,), Positive(), "unitless", f"{what} T(0)"),
                "sigma": Param((3,), Positive(), "1/mm", f"{what} extinction at unit density")}
    return {"amplitude": Param((3,), Positive(), "unitless", f"{what} T(0)"),
            "d": Param((3,), Positive(floor=1e-3), "mm", f"{what} Burley shape parameter d at unit "
                       "density")}


def painted_term(profile: str = "ramp", ramp_size: int = 8, t_max: float | None = None,
                 monotone: bool = True, fresnel: bool = False, bias: float = SHADOW_BIAS,
                 filtering: str = "bilinear", map_size: int = MAP_SIZE_DEFAULT, layers: int = 1,
                 smooth_maps: float = SMOOTH_DEFAULT, name: str = "painted_maps") -> Term:
    """The painted-maps term (see the module docstring).

    Args:
        profile, ramp_size, t_max, monotone, fresnel, bias, filtering: each layer's depth-map
            profile and thickness lookup, as :func:`~difftrans.render.depthmap.transmission_term`
            (t_max None: :data:`~difftrans.render.depthmap.T_MAX_DEFAULT`; the model factory sets
            the scene's scale).
        map_size: K, texels per side of every map.
        layers: 1 (surface) or 2 (surface and interior, each with its own profile and maps).
        smooth_maps: the smoothness weight λ of the maps' first differences (0: no penalty).
    """
    if profile not in TRANSMISSION_PROFILES:
        raise FieldError("profile", f"use one of {', '.join(TRANSMISSION_PROFILES)}, got {profile!r}.")
    if filtering not in ("bilinear", "nearest"):
        raise FieldError("filtering", f"use 'bilinear' or 'nearest', got {filtering!r}.")
    if profile == "ramp" and not (isinstance(ramp_size, int) and ramp_size >= 1):
        raise FieldError("ramp_size", f"need a whole number >= 1 of ramp texels, got {ramp_size!r}.")
    if not (isinstance(map_size, int) and map_size >= 2):
        raise FieldError("map_size", f"a map needs a whole number >= 2 of texels per side, got "
                         f"{map_size!r}.")
    if layers not in LAYERS:
        raise FieldError("layers", f"use 1 (surface) or 2 (surface and interior), got {layers!r}.")
    if not smooth_maps >= 0:
        raise FieldError("smooth_maps", f"the smoothness weight must be >= 0, got {smooth_maps!r}.")
    t_max = float(t_max if t_max is not None else T_MAX_DEFAULT)
    if not t_max > 0:
        raise FieldError("t_max", f"the thickness the ramp spans must be > 0 mm, got {t_max!r}.")
    k = int(map_size)
    prefixes = _prefixes(layers)
    axes = map_axes(k)
    fields: dict = {}
    for pre, what in zip(prefixes, ("surface layer", "interior layer"), strict=False):
        for f, spec in _profile_params(profile, ramp_size, t_max, monotone, what).items():
            fields[pre + f] = spec
        fields[pre + "density"] = Param((k, k), Positive(), "unitless",
                                        f"{what} density map m(uv): t_eff = m t (u on axis 0)", axes)
        fields[pre + "tint"] = Param((k, k, 3), Positive(), "unitless",
                                     f"{what} tint map c(uv) multiplying T (u on axis 0)", axes)
    cls = params_class(profile, layers)
    cons = cls(**fields)
    weight = float(smooth_maps)
    base = transmission_term(profile, ramp_size if profile == "ramp" else 1, t_max, monotone)

    def init(prior: Prior):
        out = dict(base.init(prior)._asdict())
        out["density"] = jnp.ones((k, k), jnp.float32)
        out["tint"] = jnp.ones((k, k, 3), jnp.float32)
        if layers == 2:
            out |= {INTERIOR + f: v for f, v in
                    _interior_guess(prior, profile, ramp_size, t_max)._asdict().items()}
            out[INTERIOR + "density"] = jnp.ones((k, k), jnp.float32)
            out[INTERIOR + "tint"] = jnp.ones((k, k, 3), jnp.float32)
        return cls(**out)

    def prepare(p, buffers=None):
        return _packed_density(p, layers)

    def render(p, buffers, light, sh, aux=None):
        s = buffers.screen
        dens = _packed_density(p, layers) if aux is None else aux
        m = map_lookup(dens, s.uv)  # [Hk, Wk, 3]: the layers' densities at the point
        t = shadowmap.depth_thickness(light.depth_map, s.position, bias, filtering)
        trans = 0.0
        for i, pre in enumerate(prefixes):
            tint = map_lookup(getattr(p, pre + "tint"), s.uv)
            trans = trans + tint * transmission_profile(_layer(p, profile, pre), m[..., i] * t,
                                                        profile, t_max)
        if fresnel:
            n_in = shadowmap.entry_normal(light.depth_map, s.position)
            t_in = fresnel_transmittance(jnp.abs(dot(n_in, sh.wi)), buffers.eta)
            t_out = fresnel_transmittance(jnp.abs(dot(s.normal, s.view)), buffers.eta)
            trans = trans * t_in * t_out
        return sh.mask * trans * sh.irradiance / jnp.pi

    penalty = None
    if weight > 0:
        def penalty(p):
            return smoothness_residuals([getattr(p, pre + f) for pre in prefixes
                                         for f in ("density", "tint")], weight)

    return Term(spec=PAINTED, name=name, params=cons, init=init, render=render,
                prepare=prepare, penalty=penalty, passes=frozenset({"depth_map"}),
                options={"profile": profile, "ramp_size": ramp_size if profile == "ramp" else 0,
                         "t_max": t_max, "monotone": bool(monotone), "fresnel": bool(fresnel),
                         "bias": float(bias), "filtering": filtering, "map_size": k,
                         "layers": int(layers), "smooth_maps": weight})


# ---------------------------------------------------------------------------------------------
# nesting: the depth-map trick is the painted trick with maps ≡ 1 (and no interior)
# ---------------------------------------------------------------------------------------------

#: the options a depth-map transmission term must share with the painted term to be taken over
_SHARED = ("profile", "ramp_size", "t_max", "monotone", "fresnel", "bias", "filtering")


def _from_transmission(term: Term, parent: Term, p):
    """The parent's profile copied into the surface layer, every map 1, the interior layer's
    profile at zero (a zero ramp, or T(0) = 0 with the initial guess's σ or d)."""
    o, po = term.options, parent.options
    diff = [k for k in _SHARED if po[k] != o[k]]
    if po["thickness"] != "map":
        diff.append("thickness")
    if diff:
        raise NestError(f"{term.name}: takes over a depth-map transmission term only with the same "
                         f"{', '.join(diff)} (parent {[po[k] for k in diff]}, this term "
                         f"{[o.get(k, 'map') for k in diff]}); build the parent with this term's "
                         "options.")
    k, layers, profile = o["map_size"], o["layers"], o["profile"]
    out = {f: jnp.asarray(v, jnp.float32) for f, v in p._asdict().items()}
    for pre in _prefixes(layers):
        out[pre + "density"] = jnp.ones((k, k), jnp.float32)
        out[pre + "tint"] = jnp.ones((k, k, 3), jnp.float32)
    if layers == 2:
        if profile == "ramp":
            out[INTERIOR + "ramp"] = jnp.zeros_like(out["ramp"])
        else:
            out[INTERIOR + "amplitude"] = jnp.zeros_like(out["amplitude"])
            width = "sigma" if profile == "exp" else "d"
            out[INTERIOR + width] = out[width]
    return params_class(profile, layers)(**out)


def _off(term: Term, prior: Prior):
    """Every tint map 0 (and every ramp 0), so the term adds nothing."""
    p = term.init(prior)
    upd = {pre + "tint": jnp.zeros_like(getattr(p, pre + "tint")) for pre in
           _prefixes(term.options["layers"])}
    if term.options["profile"] == "ramp":
        upd |= {pre + "ramp": jnp.zeros_like(getattr(p, pre + "ramp")) for pre in
                _prefixes(term.options["layers"])}
    return p._replace(**upd)


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _tables(t, p):
    o = t.options
    T = t.name
    k = o["map_size"]
    axes = map_axes(k)
    out = []
    for pre in _prefixes(o["layers"]):
        if o["profile"] == "ramp":
            out.append(table_of(f"{T}_{pre}ramp", f"{T}.{pre}ramp", getattr(p, pre + "ramp"),
                                (Axis("thickness", "mm", 0.0, float(o["t_max"])),),
                                "transmittance T(t) at unit density, unitless"))
        out.append(table_of(f"{T}_{pre}tint", f"{T}.{pre}tint", getattr(p, pre + "tint"), axes,
                            "tint map c(uv) multiplying the transmitted light, unitless"))
    density = np.asarray(_packed_density(p, o["layers"]), np.float32)
    note = ("r: the surface layer's density map (params " + T + ".density)"
            + (", g: the interior layer's (" + T + ".interior_density)" if o["layers"] == 2 else
               ", g: 0") + ", b: 0; t_eff = density * t")
    out.append(table_of(f"{T}_density", f"{T}.density", density, axes,
                        "density maps m(uv) scaling the depth-map thickness, unitless",
                        "computed", note))
    return out


#: a texel-centred bilinear lookup with clamp to edge (difftrans.render.sampling.bilinear)
_MAP = """\
$f3 dt_${name}_map($f2 uv) {
    // map texel (i, j) at uv ((i + 0.5) / K_u, (j + 0.5) / K_v): four taps, clamp to edge
    $f2 xy = $f2(uv.x * ${tn}_TEXELS_U - 0.5, uv.y * ${tn}_TEXELS_V - 0.5);
    $f2 f0 = floor(xy);
    $f2 f = xy - f0;
    $i2 i = $i2(f0);
    $i2 hi = $i2(int(${tn}_TEXELS_U) - 1, int(${tn}_TEXELS_V) - 1);
    $i2 lo = $i2(0, 0);
    $f3 a = dt_${name}_fetch(clamp(i, lo, hi)).rgb;
    $f3 b = dt_${name}_fetch(clamp(i + $i2(1, 0), lo, hi)).rgb;
    $f3 c = dt_${name}_fetch(clamp(i + $i2(0, 1), lo, hi)).rgb;
    $f3 d = dt_${name}_fetch(clamp(i + $i2(1, 1), lo, hi)).rgb;
    return (a * ((1.0 - f.x) * (1.0 - f.y)) + b * (f.x * (1.0 - f.y)) + c * ((1.0 - f.x) * f.y)
            + d * (f.x * f.y)) * ${tn}_SCALE;
}
"""


def _map_sampler(b, param: str) -> str:
    """Declare the map texture of ``param`` and its bilinear helper; the helper's name."""
    tn = b.table(param)
    name = b.luts[param].name
    b.code.append(b.r(_MAP, name=name, tn=tn))
    return f"dt_{name}_map"


def _profile_expr(b, T: str, pre: str, profile: str) -> str:
    """T_l(t) of one layer as an expression in ``t``."""
    U = lambda f: b.upper(T, pre + f)  # noqa: E731
    if profile == "ramp":
        return b.lookup(f"{T}.{pre}ramp", "t", "0.0", b.upper(T, "t_max"))
    if profile == "exp":
        b.vec(T, pre + "amplitude", "T(0) at unit density")
        b.vec(T, pre + "sigma", "extinction at unit density, 1/mm")
        return f"{U('amplitude')} * exp(-{U('sigma')} * t)"
    b.vec(T, pre + "amplitude", "T(0) at unit density")
    b.vec(T, pre + "d", "Burley shape parameter d at unit density, mm")
    return b.r(f"0.25 * {U('amplitude')} * (exp(-$v3(t) / {U('d')}) + 3.0 * "
               f"exp(-$v3(t) / (3.0 * {U('d')})))")


def _shader(b, t, p):
    o = t.options
    T = t.name
    b.need("depth")
    b.depth_filter = o["filtering"]
    b.const("float", b.upper(T, "bias"), o["bias"], "depth bias subtracted from the thickness, mm")
    b.const("float", b.upper(T, "t_max"), o["t_max"], "thickness the ramp spans (0 .. t_max), mm")
    density = _map_sampler(b, f"{T}.density")
    lines = []
    for i, pre in enumerate(_prefixes(o["layers"])):
        fn = f"dt_{T}_{pre}profile"
        b.code.append(b.r("""\
$f3 ${fn}(float t) {
    // T(t) of the ${what} layer at thickness t (mm, already scaled by its density map)
    return ${expr};
}
""", fn=fn, what="interior" if pre else "surface", expr=_profile_expr(b, T, pre, o["profile"])))
        tint = _map_sampler(b, f"{T}.{pre}tint")
        lines.append(f"    trans += {tint}(s.uv) * {fn}(m.{'xy'[i]} * t);\n")
    fresnel = fresnel_shader_lines(b, o["fresnel"])
    b.notes.append(f"{T}: bind the painted maps {T}_density (r: surface density, g: interior) and "
                   f"{T}_tint{' / ' + T + '_interior_tint' if o['layers'] == 2 else ''} "
                   "(textures.json) and fill DtSurface.uv with the atlas uv.")
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // fitted painted maps over depth-map translucency: per layer l, its density map scales the
    // thickness and its tint map the light: L = sum_l c_l(uv) T_l(m_l(uv) t) E / pi [x Fresnel]
    float t = dt_depth_thickness(s.position, ${B});
    $f3 m = ${density}(s.uv);
    $f3 trans = $v3(0.0);
${layers}${fresnel}    return trans * inc.irradiance / DT_PI;
}
""", T=T, B=b.upper(T, "bias"), density=density, layers="".join(lines), fresnel=b.r(fresnel)))


def _range(x) -> dict:
    x = np.asarray(x, np.float64)
    return {"min": rounded(x.min()), "max": rounded(x.max()), "mean": rounded(x.mean())}


def _engine(t, p) -> tuple[dict, list[str]]:
    o = t.options
    T = t.name
    layers = {}
    for pre, what in zip(_prefixes(o["layers"]), ("surface", "interior"), strict=False):
        prof = _layer(p, o["profile"], pre)
        layers[what] = {
            "profile": o["profile"],
            "profile_params": {f: rounded(np.asarray(v, np.float64)) for f, v in prof._asdict().items()},
            "density_map": {"texture": f"{T}_density ({'r' if not pre else 'g'} channel)"}
            | _range(getattr(p, pre + "density")),
            "tint_map": {"texture": f"{T}_{pre}tint"} | _range(getattr(p, pre + "tint")),
        }
    info = {"map_size": o["map_size"], "layers": layers, "t_max_mm": o["t_max"],
            "bias_mm": o["bias"], "fresnel": o["fresnel"], "filtering": o["filtering"],
            "usage": "sample every map at the shaded point's atlas uv (bilinear, clamp to edge; "
                     "texel (i, j) at ((i + 0.5)/K, (j + 0.5)/K)); per layer multiply the "
                     "depth-map thickness by its density before its profile and the result by "
                     "its tint: the exported shader (dt_term_" + T + ") does exactly this"}
    reason = ("no engine material scales its shadow-map thickness by a texture before the "
              "transmission profile (engines' thickness maps replace the thickness, they do not "
              "multiply the light's depth-map thickness); the exported shader does")
    missing = [f"{T}: the fitted painted maps modulate the depth-map thickness and tint per atlas "
               "texel; no engine setting takes them: ship the exported shader and bind its map "
               "textures with the light's depth map"]
    return {"painted_maps": info, "engines": dict.fromkeys(ENGINES, reason)}, missing


def _gl(t) -> GLNeeds:
    o = t.options
    return GLNeeds(depth_map=True, depth_normal=bool(o["fresnel"]),
                   nearest_depth_ties=o["filtering"] == "nearest")


PAINTED = TermKind(
    name="painted_maps",
    summary="depth-map transmission whose thickness and colour are modulated per atlas texel by "
            "fitted density and tint maps (one pair per layer)",
    source="Green, GDC 2004 (the seed talk: painted maps for bone, flesh, blood); Hery; Green, "
           "GPU Gems ch. 16 (depth-map translucency)",
    options=tuple(TRANSMISSION.option(n) for n in _SHARED) + (
        Option("map_size", MAP_SIZE_DEFAULT, "int", lo=2, hi=64, help="texels per side of each map"),
        Option("layers", 1, "int", lo=1, hi=2,
               help="1: surface maps | 2: surface and interior, each its own profile and maps"),
        Option("smooth_maps", SMOOTH_DEFAULT, "float", lo=0.0, hi=1e8,
               help="smoothness weight of the maps' texel differences"),
    ),
    build=painted_term, tables=_tables, shader=_shader, engine=_engine, gl=_gl, off=_off,
    nest={"transmission": Nesting(_from_transmission)})
