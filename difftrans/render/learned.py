"""A learned shading network over the passes (kind ``learned_mlp``, model ``learned``): a small
per-pixel MLP that reads what the other tricks' passes compute and decides, per pixel and per
channel, how much of each light quantity reaches the camera.

The passes carry more than the hand-made tricks use (per-pixel learners on the study's pass
features reach far higher held-out looks than the best trick; ../shared/references.md, "What the
full sweep taught"); published anchors: Vicini et al. 2019 (an MLP over local shape features
inside a path tracer), Leonard et al. 2021 (networks of ≤ 16 nodes per layer in a GPU shader).
Here the network is a game shader fitted to the path-traced reference like every trick:

    L = (1/π) · Σ_j softplus(z_j,c(f)) · Q_j,c,        z = MLP(f)

per RGB channel c, with the **light quantities** Q (all linear in the light, so the result scales
with it and is zero where no light arrives):

* Q_0 = E·max(n·l, 0)·V — the sharp, shadowed irradiance (Lambert's);
* Q_k = B_k(uv), k = 1 … K — the shadowed texel irradiance blurred in texture space by a Gaussian
  of σ_k = ``blur_mm``·2^(k−1) mm (texture-space diffusion's passes, :mod:`~difftrans.render.tsd`,
  one light map per width as :mod:`~difftrans.render.tsd_tsm`'s components), looked up bilinearly;
* Q_T = E·exp(−t/ℓ_c) — the light through the object along the light's depth map, t the
  depth-map thickness (mm) and ℓ a fitted falloff length per channel;
* Q_E = E — the light's irradiance itself, neither cosine-weighted nor shadowed: with it the
  network can light what no other quantity reaches (beyond the terminator, wider than the
  widest blur), as a view-dependent LUT over (n·l, v·l) does; its share is a function of every
  feature, so it is wrap lighting, transmission and a profile in one;

and the **features** f (F = 6 + 3K, each in a bounded range, so no input statistics are needed):
n·l, v·l, n·v (cosines, v towards the camera, l towards the light), V (shadow-map visibility, 1
with ``shadows`` off), min(t/t_max, 1), clip(κ·t_max/2, −2, 2) (mean curvature κ in 1/mm times
half the thickness span: the object's radius for the default span), and B_k,c / E_c for every
width and channel (the blurred light relative to the light's own irradiance, 0 where E = 0;
``relative = log``: ln(10⁻³ + B/E)/3 instead, which spreads the dim texels a ratio crowds at 0 —
measured no better on the skin sphere ring, benchmarks/NOTES.md).

The network: ``depth`` hidden layers of ``width`` tanh units (``depth`` = 2, ``width`` = 32: the
outside prototype's size; 16, Leonard et al.'s shader size, scored 0.80 against 0.84 held out on
the skin sphere ring, benchmarks/NOTES.md), a linear output of (K + 3)·3 values; the softplus makes every
share non-negative. Parameters: weights and biases per layer (unconstrained) and ℓ [3] mm. Its
penalty is weight decay on the weights (not the biases), ``smooth_decay`` · mean(w²) — as a
residual vector √(λ/n)·w, the regulariser the fitter's cross-validation of penalty weights
(:func:`~difftrans.fit.regularisation.choose_weights`) scales.

Start: a deterministic random network (seed 0; hidden weights N(0, 1/fan_in), output weights
×0.1) whose output biases give albedo/2 of the sharp light, albedo/2K of each blurred one and
2 % of the transmitted light and of the irradiance. Nested from Lambert (:data:`NEST_OFF`): the
output weights 0, the sharp share's bias softplus⁻¹(albedo), every other share's bias −16
(softplus(−16) ≈ 1.1·10⁻⁷: the image is Lambert's to about 10⁻⁶ of its peak, float32's own
precision).

Export: the weights as shader constants; the screen function evaluates the network per light
(about F·W + (D − 1)·W² + W·(K + 3)·3 multiply-adds) after the atlas passes of texture-space
diffusion made one light map per width (``dt_tsd_comp<k>``). No engine's material model
evaluates a network: engine blocks say it needs the custom shader.

Conventions: σ, t, ℓ, t_max in mm, κ in 1/mm, E in W/mm², output [Hk, Wk, 3] radiance; layer
weights stored [fan_in, fan_out] (f @ W).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError
from . import shadowmap
from .constraints import Positive, Real
from .depthmap import T_MAX_DEFAULT, t_max_prior
from .diffuse import BIAS_OPTION, albedo_guess, shadows_option
from .model import SHADOW_BIAS, Prior, screen_visibility
from .numerics import dot, safe_div
from .sampling import bilinear, uv_to_texel
from .separable import ladder_sigmas as blur_sigmas
from .term import GLNeeds, Nesting, Option, Param, Term, TermKind
from .tsd import EDGES, GaussTSD, blur_texture, prepare_blur, texel_irradiance

__all__ = ["LearnedMLP", "learned_term", "blur_sigmas", "features", "light_quantities",
           "network", "n_features", "n_quantities", "FEATURES", "NEST_OFF", "LEARNED"]

#: the features that do not depend on the blur widths, in input order (then B_k,c / E_c)
FEATURES = ("n_dot_l", "v_dot_l", "n_dot_v", "visibility", "thickness", "curvature")
#: the output bias of a share switched off (softplus(−16) ≈ 1.1e-7)
NEST_OFF = -16.0
#: the falloff length ℓ (mm) of a term nested from Lambert (its share is off, so it does not
#: reach the image)
NEST_FALLOFF = 5.0
#: the seed of the start network
SEED = 0


class LearnedMLP(NamedTuple):
    w_in: jax.Array  # [F, W] first layer
    b_in: jax.Array  # [W]
    w_hid: jax.Array  # [D − 1, W, W] further hidden layers
    b_hid: jax.Array  # [D − 1, W]
    w_out: jax.Array  # [W, (K + 3)·3] output layer
    b_out: jax.Array  # [(K + 3)·3]
    falloff: jax.Array  # [3] ℓ, mm


def n_features(n_blur: int) -> int:
    return len(FEATURES) + 3 * n_blur


def n_quantities(n_blur: int) -> int:
    """Light quantities: the sharp one, one per blur width, the transmitted one, the light's own
    irradiance."""
    return n_blur + 3


def _softplus_inv(y):
    y = np.asarray(y, np.float64)
    return np.log(np.expm1(np.maximum(y, 1e-12)))


def light_quantities(p, buffers, light, sh, maps, *, shadows: bool, bias: float):
    """([Hk, Wk, K + 3, 3] the light quantities Q, [Hk, Wk, 1] V, [Hk, Wk] t) of one light from
    its blurred light maps ``maps`` (K × [N, N, 3])."""
    s = buffers.screen
    n = buffers.uv.mask.shape[0]
    vis = screen_visibility(buffers, light, bias) if shadows else jnp.ones_like(sh.n_dot_l)
    sharp = sh.irradiance * jnp.maximum(sh.n_dot_l, 0.0) * vis
    texel = uv_to_texel(s.uv, n, n)
    blurred = [bilinear(m, texel, mode="clamp") for m in maps]
    t = shadowmap.depth_thickness(light.depth_map, s.position, bias)
    through = sh.irradiance * jnp.exp(-t[..., None] / p.falloff)
    return jnp.stack([sharp, *blurred, through, sh.irradiance], axis=-2), vis, t


#: the relative blurred light's encodings: ``ratio`` B/E, ``log`` ln(LOG_FLOOR + B/E) / LOG_SCALE
RELATIVE = ("ratio", "log")
#: the floor of the log encoding (B/E below it reads as "no light"): a back-lit texel's blurred
#: light is 10⁻³–10⁻² of the light's irradiance, so the log spreads what the ratio crowds at 0
LOG_FLOOR = 1e-3
#: the log encoding's divisor: ln(LOG_FLOOR) / LOG_SCALE ≈ −2.3, so it spans about [−2.3, 0.1]
LOG_SCALE = 3.0


def features(buffers, sh, q, vis, t, *, t_max: float, relative: str = "ratio"):
    """[Hk, Wk, F] the network's inputs (see the module docstring for their order and ranges)."""
    s = buffers.screen
    nl = sh.n_dot_l[..., 0]
    vl = dot(s.view, sh.wi)[..., 0]
    nv = dot(s.normal, s.view)[..., 0]
    thick = jnp.minimum(t / t_max, 1.0)
    curv = s.curvature if s.curvature is not None else jnp.zeros_like(nl)
    curv = jnp.clip(curv * (0.5 * t_max), -2.0, 2.0)
    # B/E: 0 where the light's irradiance is 0 (no light: the shares multiply a zero anyway)
    rel = safe_div(q[..., 1:-2, :], sh.irradiance[..., None, :], 1e-30)
    if relative == "log":  # an option, not a traced value
        rel = jnp.log(LOG_FLOOR + rel) / LOG_SCALE
    rel = rel.reshape(rel.shape[:-2] + (-1,))  # [Hk, Wk, 3K]: width-major, then channel
    return jnp.concatenate([jnp.stack([nl, vl, nv, vis[..., 0], thick, curv], -1), rel], -1)


def network(p, f):
    """z [..., (K + 3)·3] of features f [..., F]: tanh hidden layers, a linear output."""
    h = jnp.tanh(f @ p.w_in + p.b_in)
    for i in range(p.w_hid.shape[0]):
        h = jnp.tanh(h @ p.w_hid[i] + p.b_hid[i])
    return h @ p.w_out + p.b_out


def _start(width: int, depth: int, n_in: int, n_out: int, key=None):
    """(w_in, b_in, w_hid, b_hid, w_out) of the deterministic start network."""
    key = jax.random.PRNGKey(SEED) if key is None else key
    k1, k2, k3 = jax.random.split(key, 3)
    w_in = jax.random.normal(k1, (n_in, width)) / np.sqrt(n_in)
    w_hid = jax.random.normal(k2, (depth - 1, width, width)) / np.sqrt(width)
    w_out = 0.1 * jax.random.normal(k3, (width, n_out)) / np.sqrt(width)
    z = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
    return (w_in.astype(jnp.float32), z(width), w_hid.astype(jnp.float32), z(depth - 1, width),
            w_out.astype(jnp.float32))


def learned_term(width: int = 32, depth: int = 2, n_blur: int = 4, blur_mm: float = 0.5,
                 t_max: float | None = None, smooth_decay: float = 1e-3, relative: str = "ratio",
                 stretch: bool = True,
                 edge: str = "dilate", levels: int = 3, shadows: bool = True,
                 bias: float = SHADOW_BIAS, name: str = "learned_mlp") -> Term:
    """The learned shading network term (see the module docstring).

    Args:
        width, depth: hidden units per layer and hidden layers.
        n_blur, blur_mm: the K texture-space blur widths σ_k = blur_mm·2^(k−1), mm.
        t_max: the thickness the thickness feature spans, mm (None: the depth map's default; the
            model factory sets the scene's scale).
        smooth_decay: the weight decay (0: off).
        relative: the blurred light's encoding as a feature (:data:`RELATIVE`).
        stretch, edge, levels: texture-space diffusion's blur options (:mod:`.tsd`).
        shadows: shadow-map visibility (of the sharp light, the texel irradiance and a feature).
        bias: shadow- and depth-map bias, mm.
    """
    if edge not in EDGES:
        raise FieldError("edge", f"use one of {EDGES}, got {edge!r}.")
    if relative not in RELATIVE:
        raise FieldError("relative", f"use one of {RELATIVE}, got {relative!r}.")
    if stretch and levels < 2:
        raise FieldError("levels", f"the stretch correction needs >= 2 density levels, got {levels}.")
    width, depth, n_blur = int(width), int(depth), int(n_blur)
    t_max = float(t_max if t_max is not None else T_MAX_DEFAULT)
    n_in, n_q = n_features(n_blur), n_quantities(n_blur)
    n_out = 3 * n_q
    sigmas = blur_sigmas(blur_mm, n_blur)
    real = lambda shape, what: Param(shape, Real(), "unitless", what)  # noqa: E731
    params = LearnedMLP(
        real((n_in, width), "first layer weights [feature, unit]"),
        real((width,), "first layer biases"),
        real((depth - 1, width, width), "further hidden layers' weights [layer, in, out]"),
        real((depth - 1, width), "further hidden layers' biases"),
        real((width, n_out), "output weights [unit, share]: shares ordered (sharp, blur 1..K, "
                             "through, irradiance) x (r, g, b)"),
        real((n_out,), "output biases; share = softplus(output)"),
        Param((3,), Positive(floor=1e-3), "mm", "falloff length l of the light through the depth-map "
                                                 "thickness: Q_T = E exp(-t / l)"))

    def light_maps(buffers, light):
        """[K, N, N, 3] the light's blurred light maps: the widths are options, not parameters,
        so this is the term's per-light cache (computed once per fit)."""
        uv = buffers.uv
        irr = texel_irradiance(uv, light, shadows, bias)
        preps = [prepare_blur(GaussTSD(None, jnp.full(3, s, jnp.float32), None), "gauss", uv,
                              stretch=stretch, edge=edge, levels=levels) for s in sigmas]
        return jnp.stack([blur_texture(irr, uv, a, edge) for a in preps])

    def render(p, buffers, light, sh, aux=None):
        maps = list(term.cached(light, buffers))
        q, vis, t = light_quantities(p, buffers, light, sh, maps, shadows=shadows, bias=bias)
        f = features(buffers, sh, q, vis, t, t_max=t_max, relative=relative)
        share = jax.nn.softplus(network(p, f)).reshape(q.shape)
        return sh.mask * jnp.sum(share * q, axis=-2) / jnp.pi

    def init(prior: Prior):
        albedo = np.asarray(albedo_guess(prior), np.float64)
        b_out = np.stack([_softplus_inv(0.5 * albedo)]
                         + [_softplus_inv(0.5 * albedo / n_blur)] * n_blur
                         + [_softplus_inv(0.02 * albedo)] * 2).reshape(-1)
        falloff = np.maximum(4.0 * np.asarray(prior.burley_d, np.float64), 0.01)
        return LearnedMLP(*_start(width, depth, n_in, n_out), jnp.asarray(b_out, jnp.float32),
                          jnp.asarray(falloff, jnp.float32))

    penalty = None
    if smooth_decay > 0:
        def penalty(p):
            w = jnp.concatenate([p.w_in.reshape(-1), p.w_hid.reshape(-1), p.w_out.reshape(-1)])
            return w * jnp.sqrt(smooth_decay / w.size)

    options = {"width": width, "depth": depth, "n_blur": n_blur, "blur_mm": float(blur_mm),
               "t_max": t_max, "smooth_decay": float(smooth_decay),
               "relative": relative, "stretch": bool(stretch),
               "edge": edge, "levels": int(levels), "shadows": bool(shadows), "bias": float(bias),
               # the atlas passes' kernel (:func:`~difftrans.render.separable.blur_kernel`)
               "kernel": "ladder"}
    passes = {"uv", "depth_map", "curvature"} | ({"shadow_map"} if shadows else set())
    term = Term(spec=LEARNED, name=name, params=params, init=init, render=render,
                penalty=penalty, passes=frozenset(passes), options=options, light_cache=light_maps,
                shadow_bias=bias if shadows else None)
    return term


# ---------------------------------------------------------------------------------------------
# nesting: Lambert with every other share off
# ---------------------------------------------------------------------------------------------


def _from_lambert(term: Term, parent: Term, p) -> LearnedMLP:
    o = term.options
    n_in, n_q = n_features(o["n_blur"]), n_quantities(o["n_blur"])
    w_in, b_in, w_hid, b_hid, w_out = _start(o["width"], o["depth"], n_in, 3 * n_q)
    b_out = np.full((n_q, 3), NEST_OFF)
    b_out[0] = _softplus_inv(np.asarray(p.albedo, np.float64))
    return LearnedMLP(w_in, b_in, w_hid, b_hid, jnp.zeros_like(w_out),
                      jnp.asarray(b_out.reshape(-1), jnp.float32),
                      jnp.full(3, NEST_FALLOFF, jnp.float32))


# ---------------------------------------------------------------------------------------------
# export: tsd's atlas passes with one light map per width, the network as constants
# ---------------------------------------------------------------------------------------------

TERM = """\
float dt_${T}_tanh(float x) {
    // tanh, overflow-safe (|x| > 15 is +-1 in float32)
    float e2 = exp(2.0 * clamp(x, -15.0, 15.0));
    return (e2 - 1.0) / (e2 + 1.0);
}

$f3 dt_${T}_softplus($f3 z) {
    return max(z, $v3(0.0)) + log($v3(1.0) + exp(-abs(z)));
}

$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // learned shading network: (1 / pi) sum_j softplus(z_j) Q_j, z = MLP(features)
    float nl = dot(s.normal, inc.wi);
    float vis = ${vis};
    float t = dt_depth_thickness(s.position, ${B});
    $f3 e = inc.irradiance;
    $f3 q[${NQ}];
    q[0] = e * (max(nl, 0.0) * vis);
${blurs}    q[${LAST}] = e * exp(-$v3(t) / ${FALLOFF});
    q[${LAST} + 1] = e;
    float f[${NF}];
    f[0] = nl;
    f[1] = dot(s.view, inc.wi);
    f[2] = dot(s.normal, s.view);
    f[3] = vis;
    f[4] = min(t / ${TMAX}, 1.0);
    f[5] = clamp(s.curvature * (0.5 * ${TMAX}), -2.0, 2.0);
${rel}    float h[${W}];
    for (int j = 0; j < ${W}; ++j) {
        float a = ${P}_B_IN[j];
        for (int i = 0; i < ${NF}; ++i) a += ${P}_W_IN[i * ${W} + j] * f[i];
        h[j] = dt_${T}_tanh(a);
    }
${hidden}    $f3 outc = $v3(0.0);
    for (int k = 0; k < ${NQ}; ++k) {
        $f3 z = $f3(${P}_B_OUT[3 * k], ${P}_B_OUT[3 * k + 1], ${P}_B_OUT[3 * k + 2]);
        for (int j = 0; j < ${W}; ++j) {
            int o = j * ${NO} + 3 * k;
            z += h[j] * $f3(${P}_W_OUT[o], ${P}_W_OUT[o + 1], ${P}_W_OUT[o + 2]);
        }
        outc += dt_${T}_softplus(z) * q[k];
    }
    return outc / DT_PI;
}
"""

HIDDEN = """\
    float g[${W}];
    for (int l = 0; l < ${D1}; ++l) {
        for (int j = 0; j < ${W}; ++j) {
            float a = ${P}_B_HID[l * ${W} + j];
            for (int i = 0; i < ${W}; ++i) a += ${P}_W_HID[(l * ${W} + i) * ${W} + j] * h[i];
            g[j] = dt_${T}_tanh(a);
        }
        for (int j = 0; j < ${W}; ++j) h[j] = g[j];
    }
"""


def _shader(b, t, p):
    from .tsd import shader_passes
    from .tsd_tsm import component_pass

    o = t.options
    T, P = t.name, b.upper(t.name)
    K = o["n_blur"]
    b.need("depth")
    b.const("float", b.upper(T, "bias"), o["bias"], "shadow- and depth-map bias, mm")
    b.const("float", b.upper(T, "t_max"), o["t_max"], "thickness the thickness feature spans, mm")
    b.vec(T, "falloff", "falloff length l of the light through the depth-map thickness per channel, mm")
    arrays = [b.d.const_floats(f"{P}_{fld.upper()}", np.asarray(getattr(p, fld), np.float64).reshape(-1),
                               f"learned network: {fld} (row-major {list(np.shape(getattr(p, fld)))})")
              for fld in ("w_in", "b_in", "w_hid", "b_hid", "w_out", "b_out")
              if np.size(getattr(p, fld))]
    vis = b.visibility(o["shadows"], b.upper(T, "bias"))
    code = [shader_passes(b, t, p)]
    code.append(component_pass(b, K, "read by the learned network as one of its light quantities"))
    blurs = "".join(f"    q[{k + 1}] = dt_tsd_comp{k}_sample(s.uv).rgb;\n" for k in range(K))
    enc = ("log(${F} + (abs(e.${c}) > 1e-30 ? q[${k}].${c} / e.${c} : 0.0)) / ${S}"
           if o["relative"] == "log" else "abs(e.${c}) > 1e-30 ? q[${k}].${c} / e.${c} : 0.0")
    rel = "".join(b.r("    f[${i}] = " + enc + ";\n", F=repr(LOG_FLOOR), S=repr(LOG_SCALE),
                      i=str(len(FEATURES) + 3 * k + j), k=str(k + 1), c="xyz"[j])
                  for k in range(K) for j in range(3))
    hidden = b.r(HIDDEN, W=str(o["width"]), D1=str(o["depth"] - 1), P=P, T=T) if o["depth"] > 1 else ""
    code += arrays
    code.append(b.r(TERM, T=T, P=P, vis=vis, B=b.upper(T, "bias"), NQ=str(K + 3), LAST=str(K + 1),
                    FALLOFF=b.upper(T, "falloff"), NF=str(n_features(K)), TMAX=b.upper(T, "t_max"),
                    W=str(o["width"]), NO=str(3 * (K + 3)), blurs=blurs, rel=rel, hidden=hidden))
    b.code.append("\n".join(code))


def _engine(t, p):
    o = t.options
    n = sum(int(np.size(x)) for x in p)
    eng = {"learned_network": {
        "inputs": list(FEATURES) + [f"blur{k}_{c}_over_E" for k in range(o["n_blur"]) for c in "rgb"],
        "hidden": [o["width"]] * o["depth"], "activation": "tanh",
        "outputs": "softplus shares of (sharp, blur 1..K, through, irradiance) x (r, g, b)",
        "blur_sigma_mm": [float(x) for x in blur_sigmas(o["blur_mm"], o["n_blur"])],
        "parameters": n,
        "engines": "needs the exported custom shader (dt_term_" + t.name + "): no engine's "
                   "material model evaluates a network"}}
    missing = [f"{t.name}: a learned network has no engine material setting; ship the exported "
               "shader and its texture-space passes"]
    return eng, missing


def _gl(t) -> GLNeeds:
    o = t.options
    return GLNeeds(depth_map=True, shadow_ties=o["shadows"], texture_space=True, component_maps=True)


def _blur_prior(prior) -> float:
    """Half the widest channel's Burley d, mm (the ladder then spans ~d/2 … 4d for 4 widths)."""
    return float(np.clip(0.5 * np.max(prior.burley_d), 0.01, 100.0))


LEARNED = TermKind(
    name="learned_mlp",
    summary="learned: a per-pixel tanh MLP over the passes (thickness, curvature, texture-space "
            "blurred irradiance) weighting each light quantity per channel",
    source="Vicini et al. 2019; Leonard et al. 2021 (shader-sized networks); this project",
    options=(
        Option("width", 32, "int", lo=1, hi=64, help="hidden units per layer"),
        Option("depth", 2, "int", lo=1, hi=4, help="hidden layers"),
        Option("n_blur", 4, "int", lo=1, hi=6, help="texture-space blur widths (blur_mm x 2^k)"),
        Option("blur_mm", 0.5, "float", lo=0.01, hi=100.0, prior=_blur_prior,
               help="the narrowest blur's sigma, mm"),
        Option("t_max", T_MAX_DEFAULT, "float", lo=1e-3, hi=1e5, prior=t_max_prior,
               help="thickness the thickness feature spans, mm"),
        Option("smooth_decay", 1e-3, "float", lo=0.0, hi=1e8, help="weight decay on the network's weights"),
        Option("relative", "ratio", "str", choices=RELATIVE,
               help="the blurred light's encoding as an input: B/E, or ln(1e-3 + B/E) / 3"),
        Option("stretch", True, "bool", help="correct the blur width for UV stretch"),
        Option("edge", "dilate", "str", choices=EDGES, help="chart edges of the blur"),
        Option("levels", 3, "int", lo=1, hi=8, help="texel-density levels of the stretch correction"),
        shadows_option(), BIAS_OPTION,
    ),
    build=learned_term, shader=_shader, engine=_engine, gl=_gl,
    nest={"lambert": Nesting(_from_lambert)})
