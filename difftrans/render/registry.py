"""The named models (``--model NAME``) built from the terms, with their options.

=============== =============================================== ===================================
name            terms                                            options (defaults)
=============== =============================================== ===================================
``lambert``     Lambert                                          shadows (True)
``wrap``        wrap lighting, per-channel w                     variant: wrap|energy|baked (wrap),
                                                                 ramp_size (16), shadows (False)
``depthmap``    front diffuse + depth-map transmission           front: lambert|wrap (wrap),
                                                                 shadows (True, the front term),
                                                                 profile: ramp|exp|burley (ramp),
                                                                 ramp_size (8), fresnel (False),
                                                                 bias, filtering, thickness: map|
                                                                 exact|inside, monotone (True)
``fog``         volume fog over the backdrop                     form: physical|ramp|ramp_add
                                                                 (physical), ramp_size (8)
``tsd``         texture-space diffusion                          kernel: gauss|gaussians|burley
                                                                 (gauss), n_gauss (2), mix (True),
                                                                 stretch (True), edge: dilate|
                                                                 chart|normalize|none, shadows
                                                                 (True), levels (3)
``combined``    texture-space diffusion + transmission           the tsd and depthmap options
``preintegrated`` Penner pre-integrated LUT                      lut: profile|grid, kernel:
                                                                 burley|gaussians, grid (8, 4),
                                                                 kappa_max
=============== =============================================== ===================================

``make_model(name, prior, **options)``: ``prior`` (from :func:`prior_from_scene`) sets scene-scale
defaults (ramp thickness range, curvature range); unknown options are an error naming them.
"""

from __future__ import annotations

import inspect

from .depthmap import transmission_term
from .diffuse import lambert_term, wrap_term
from .fog import fog_term
from .model import Model, Prior
from .preintegrated import preintegrated_term
from .tsd import tsd_term

__all__ = ["MODEL_NAMES", "make_model", "model_options"]

MODEL_NAMES = ("lambert", "wrap", "depthmap", "fog", "tsd", "combined", "preintegrated")

_TRANS_OPTS = {"profile", "ramp_size", "fresnel", "bias", "filtering", "thickness", "monotone", "t_max"}
_TSD_OPTS = {"kernel", "n_gauss", "mix", "stretch", "edge", "shadows", "bias", "levels"}


def _pick(fn, opts: dict, allowed: set, rename: dict | None = None) -> dict:
    rename = rename or {}
    out = {}
    params = inspect.signature(fn).parameters
    for k in allowed:
        if k in opts:
            key = rename.get(k, k)
            if key in params:
                out[key] = opts[k]
    return out


def model_options(name: str) -> set[str]:
    return {
        "lambert": {"shadows", "bias"},
        "wrap": {"variant", "ramp_size", "shadows", "bias"},
        "depthmap": {"front", "wrap_variant", "shadows"} | _TRANS_OPTS,
        "fog": {"form", "ramp_size", "t_max"},
        "tsd": _TSD_OPTS,
        "combined": _TSD_OPTS | _TRANS_OPTS | {"trans_bias"},
        "preintegrated": {"lut", "kernel", "n_gauss", "grid", "table_size", "kappa_max", "shadows", "bias"},
    }[name]


def make_model(name: str, prior: Prior | None = None, **options) -> Model:
    """A named model with options.

    Raises:
        ValueError: unknown model or option.
    """
    if name not in MODEL_NAMES:
        raise ValueError(f"model: unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)} "
                         "(or 'auto' for model selection in `difftrans fit`).")
    unknown = set(options) - model_options(name)
    if unknown:
        raise ValueError(f"model {name}: unknown option(s) {', '.join(sorted(unknown))}; "
                         f"allowed: {', '.join(sorted(model_options(name)))}.")
    t_max = options.get("t_max", prior.thickness_scale if prior is not None else None)
    if name == "lambert":
        terms = (lambert_term(**options),)
    elif name == "wrap":
        terms = (wrap_term(**options),)
    elif name == "depthmap":
        front = options.get("front", "wrap")
        shadows = options.get("shadows", True)
        if front == "lambert":
            diffuse = lambert_term(shadows=shadows)
        elif front == "wrap":
            diffuse = wrap_term(variant=options.get("wrap_variant", "wrap"), shadows=shadows)
        else:
            raise ValueError(f"front: use 'lambert' or 'wrap', got {front!r}.")
        trans = transmission_term(**(_pick(transmission_term, options, _TRANS_OPTS) | {"t_max": t_max}))
        terms = (diffuse, trans)
    elif name == "fog":
        terms = (fog_term(**(_pick(fog_term, options, {"form", "ramp_size"}) | {"t_max": t_max})),)
    elif name == "tsd":
        terms = (tsd_term(**_pick(tsd_term, options, _TSD_OPTS)),)
    elif name == "combined":
        topts = _pick(transmission_term, options, _TRANS_OPTS - {"bias"})
        if "trans_bias" in options:
            topts["bias"] = options["trans_bias"]
        terms = (tsd_term(**_pick(tsd_term, options, _TSD_OPTS)),
                 transmission_term(**(topts | {"t_max": t_max})))
    else:
        kmax = options.get("kappa_max", 5.0 / prior.radius if prior is not None else 0.5)
        opts = _pick(preintegrated_term, options, model_options(name)) | {"kappa_max": kmax}
        terms = (preintegrated_term(**opts),)
    all_opts = dict(options)
    if t_max is not None and name in ("depthmap", "fog", "combined"):
        all_opts.setdefault("t_max", t_max)
    if name == "preintegrated":  # the prior-derived default, so make_model(name, **options) rebuilds it
        all_opts.setdefault("kappa_max", kmax)
    return Model(name=name, terms=terms, options=all_opts, over_backdrop=(name == "fog"))
