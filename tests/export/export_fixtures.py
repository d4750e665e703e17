"""Shared set-up of the export tests: every model configuration whose exported code differs, the
tiny scenes they run on, and builders for params documents and inputs (no fitting: parameters are
the model's physical guess perturbed in unconstrained space, so every channel differs).

Scenes: ``skin_sphere`` (point light), ``capsule_spot`` (spot), ``marble_dielectric``
(directional light, rough-dielectric boundary: the GGX lobe is exported too) and ``fog_volume``
(fog, with opaque solids: a separate shadow map), all 32×32 with one light, 64² light maps and a
64² atlas.
"""

from __future__ import annotations

import functools
import json
import os

import jax

from difftrans.render.registry import MODELS
from tests.configs import EXPORT, EXPORT_PER_MODEL
from tests.scenes import tiny

RES = (32, 32)
PASS_KW = {"shadow_resolution": 64, "uv_resolution": 64, "backdrop_spp": 4}

#: label -> (model name, options): every exported code path (the shared registry, tests/configs.py)
CONFIGS = EXPORT

#: configurations also checked under a spot and a directional light (with specular): one per
#: object model (tests/configs.py's EXPORT_PER_MODEL; a fog scene has its own light)
LIGHT_KIND_CONFIGS = tuple(sorted(label for model, label in EXPORT_PER_MODEL.items()
                                  if MODELS[model].scene_kind == "object"))


def built(label: str):
    """The configuration's model without a scene (the default prior): its structure only."""
    from difftrans.render.registry import make_model

    name, opts = CONFIGS[label]
    return make_model(name, **opts)


def labels_where(pred) -> list[str]:
    """The export configurations whose model has a term for which ``pred(term)`` holds."""
    return [k for k in CONFIGS if any(pred(t) for t in built(k).terms)]


def has_tables(term) -> bool:
    """The term exports lookup textures (a table hook, or a parameter with table axes)."""
    return term.spec.tables is not None or any(f.axes for f in term.fields().values())


def scene_for(label: str, kind: str = "point") -> str:
    if CONFIGS[label][0] == "fog":
        return "fog_volume"
    return {"point": "skin_sphere", "spot": "capsule_spot", "directional": "marble_dielectric"}[kind]


@functools.cache
def scene(name: str):
    return tiny(name, RES, 1)


@functools.cache
def model_params(label: str, scene_name: str, seed: int = 3):
    """(model, params) for a configuration on a scene: the physical guess, perturbed."""
    from difftrans.render.model import prior_from_scene
    from difftrans.render.registry import make_model

    sc = scene(scene_name)
    prior = prior_from_scene(sc)
    name, opts = CONFIGS[label]
    model = make_model(name, prior, **opts)
    params = model.random_init(jax.random.PRNGKey(seed), prior, 0.3)
    return model, params


def document(label: str, scene_name: str | None = None) -> dict:
    """A params.json document (the fit's layout) for a configuration."""
    from difftrans.export import params_document_for

    scene_name = scene_name or scene_for(label)
    sc = scene(scene_name)
    model, params = model_params(label, scene_name)
    return params_document_for(model, params, eta=sc.eta, boundary=sc.boundary.type,
                               roughness=sc.boundary.roughness, scene=sc.name, scene_hash=sc.hash())


def loaded(label: str, scene_name: str | None = None):
    from difftrans.export import parse_params

    return parse_params(document(label, scene_name))


def write_document(doc: dict, folder) -> str:
    path = os.path.join(str(folder), "params.json")
    with open(path, "w") as f:
        json.dump(doc, f)
    return path


@functools.cache
def inputs(label: str, scene_name: str):
    """The model's passes (plus the depth map its exported shader reads) on the tiny scene."""
    from difftrans.export.gl import shader_passes
    from difftrans.passes import PassOptions, build_inputs

    model, _ = model_params(label, scene_name)
    return build_inputs(scene(scene_name), shader_passes(model), PassOptions(**PASS_KW))


def light0(inp):
    return jax.tree.map(lambda x: x[0], inp.lights)
