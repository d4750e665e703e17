"""The model configurations the tests run: every model of the registry at its defaults (labelled
by the model's name, read from :data:`~difftrans.render.registry.MODEL_NAMES`, so a new model is
tested without an edit here) and the option values that change a code path (JAX model,
gradients, exported shaders, GL check), listed in :data:`VARIANTS`.

Each configuration is compiled once per test process, so options are combined rather than one
per config. ``export=False`` marks configurations the exporter does not support (with the
reason); ``render=False`` those that add nothing to the JAX model tests (their code paths are
covered by other configurations) but do to the exported shaders. A variant labelled with a
model's name replaces that model's default configuration.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from difftrans.render.registry import MODEL_NAMES


@dataclass(frozen=True)
class Config:
    model: str
    options: dict = field(default_factory=dict)
    render: bool = True
    export: bool = True


VARIANTS = {
    "lambert_noshadow": Config("lambert", {"shadows": False}, render=False),
    "wrap": Config("wrap", render=False),
    "wrap_energy_shadow": Config("wrap", {"variant": "energy", "shadows": True}),
    "wrap_baked": Config("wrap", {"variant": "baked", "ramp_size": 9, "shadows": False}),
    # the default (shadowed ramp) is exported; the JAX tests run it unshadowed
    "depthmap": Config("depthmap", render=False),
    "depthmap_ramp": Config("depthmap", {"shadows": False}),
    "depthmap_ramp_nearest": Config("depthmap", {"monotone": False, "filtering": "nearest",
                                                 "front": "lambert"}, render=False),
    "depthmap_exp_fresnel": Config("depthmap", {"profile": "exp", "fresnel": True, "front": "lambert",
                                                "shadows": False}),
    "depthmap_burley": Config("depthmap", {"profile": "burley", "wrap_variant": "energy"}, render=False),
    "depthmap_burley_exact": Config("depthmap", {"profile": "burley", "thickness": "exact",
                                                 "fresnel": True, "wrap_variant": "energy",
                                                 "shadows": False}),
    "fog": Config("fog"),
    "fog_ramp": Config("fog", {"form": "ramp", "ramp_size": 6}),
    "fog_ramp_add": Config("fog", {"form": "ramp_add", "ramp_size": 5}),
    "tsd": Config("tsd"),
    "tsd_gaussians_norm": Config("tsd", {"kernel": "gaussians", "n_gauss": 3, "edge": "normalize"}),
    "tsd_burley_none": Config("tsd", {"kernel": "burley", "edge": "none", "stretch": False,
                                      "mix": False, "shadows": False}),
    # the exported separable blur has no per-chart-group mode (engines blur the whole atlas)
    "tsd_chart": Config("tsd", {"edge": "chart", "shadows": False, "levels": 2}, export=False),
    "combined": Config("combined", {"trans_bias": 0.2, "monotone": False, "filtering": "nearest"}),
    "preintegrated": Config("preintegrated", {"table_size": (16, 8), "shadows": False}),
    "preintegrated_gaussians": Config("preintegrated", {"kernel": "gaussians", "n_gauss": 2,
                                                        "table_size": (16, 8), "shadows": True}),
    "preintegrated_grid": Config("preintegrated", {"lut": "grid", "grid": (6, 3), "shadows": False}),
    # the fitted view-dependent table: the 2D default (export), monotone grid with shadows, the
    # low-order (Bernstein) v·l form, thickness slices (the render configs keep tables small so
    # every texel is reached by the 8×8 gradient tests), and slices × poly × monotone (export)
    "lut": Config("lut", render=False),
    "lut_monotone": Config("lut", {"table_size": (6, 2), "monotone": True}),
    "lut_poly": Config("lut", {"vl_form": "poly", "vl_degree": 2, "table_size": (6, 5),
                               "shadows": False}),
    "lut_thick": Config("lut", {"slices": 2, "table_size": (5, 2), "shadows": False}),
    "lut_thick_poly": Config("lut", {"slices": 4, "vl_form": "poly", "monotone": True},
                             render=False),
    "transmittance": Config("transmittance"),
    "transmittance_fitted_nearest": Config("transmittance", {"profile": "fitted", "filtering": "nearest",
                                                             "front": "wrap", "shadows": False}),
    "transmittance_hdrp_thick": Config("transmittance", {"form": "hdrp"}),
    "transmittance_hdrp_thin": Config("transmittance", {"form": "hdrp", "mode": "thin",
                                                        "shadows": False}),
    "localthickness": Config("localthickness"),
    "localthickness_talk": Config("localthickness", {"per_channel": False, "front": "wrap",
                                                     "wrap_variant": "energy"}),
    # separable screen-space SSS: d'Eon Gaussians, 17 taps, follow surface, shadowed; and Burley,
    # 25 taps (the reference's range 3), no depth test, unshadowed
    "ssss": Config("ssss"),
    "ssss_burley": Config("ssss", {"profile": "burley", "taps": 25, "correction": 0.0,
                                   "shadows": False}),
    # Filament's subsurface model: constant thickness, shadowed; thickness from the depth map
    "filament": Config("filament"),
    "filament_map": Config("filament", {"thickness": "map", "shadows": False}),
    # two-sided wrap: Unreal's GGX back lobe, shadowed; a Lambertian back side, unshadowed
    "twosided": Config("twosided"),
    "twosided_lambert": Config("twosided", {"lobe": "lambert", "shadows": False}, render=False),
    # TSD + translucent shadow map: one Gaussian (the light map is the component), shadowed, mixed;
    # two Gaussians (per-component maps), normalised edges, no stretch, no mix, unshadowed
    "tsd_tsm": Config("tsd_tsm"),
    "tsd_tsm_gaussians": Config("tsd_tsm", {"kernel": "gaussians", "n_gauss": 2, "edge": "normalize",
                                            "stretch": False, "mix": False, "shadows": False}),
    # the learned network: defaults (4 blur widths, 2 hidden layers of 32, shadowed); one hidden
    # layer of 4 over 2 widths, normalised edges, no stretch, unshadowed
    "learned": Config("learned"),
    "learned_small": Config("learned", {"width": 4, "depth": 1, "n_blur": 2, "edge": "normalize",
                                        "stretch": False, "shadows": False, "relative": "log"}),
    # marched single scattering: 8 samples, HG phase, Fresnel, refraction, clipped at the view
    # thickness, on Lambert (shadowed); 2 straight isotropic samples, no clip, on an energy wrap
    "marched": Config("marched"),
    "marched_small": Config("marched", {"samples": 2, "clip": False, "phase": "isotropic",
                                        "fresnel": False, "refract": False, "front": "wrap",
                                        "wrap_variant": "energy", "shadows": False}),
    # fitted painted maps: the defaults (16² maps, one layer, ramp, on wrap, shadowed: export);
    # two layers of 3² maps over 4-texel ramps (every texel reached by the 8×8 gradient tests);
    # the exponential profile with Fresnel and nearest depth taps on Lambert (export)
    "painted": Config("painted", render=False),
    "painted_layers": Config("painted", {"layers": 2, "map_size": 3, "ramp_size": 4,
                                         "shadows": False}),
    "painted_exp": Config("painted", {"profile": "exp", "fresnel": True, "filtering": "nearest",
                                      "front": "lambert", "map_size": 4, "layers": 2},
                          render=False),
}

CONFIGS = {name: Config(name) for name in MODEL_NAMES} | VARIANTS

#: the JAX model / gradient tests' configurations: label -> (model, options)
RENDER = {k: (c.model, c.options) for k, c in CONFIGS.items() if c.render}
#: the export tests' configurations
EXPORT = {k: (c.model, c.options) for k, c in CONFIGS.items() if c.export}


def _per_model(configs: dict) -> dict[str, str]:
    out = {}
    for label, (model, _) in configs.items():
        if label == model or model not in out:
            out[model] = label
    return out


#: one configuration per model for the checks that cost seconds per configuration (eager
#: evaluation, the light loop): the model's default when the render tests run it, else its first
PER_MODEL = _per_model(RENDER)
#: the same over the export configurations (the checks under other light kinds)
EXPORT_PER_MODEL = _per_model(EXPORT)
