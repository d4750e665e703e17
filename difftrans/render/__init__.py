"""G-buffers and the differentiable JAX image models of the real-time tricks."""

from .buffers import Buffers, LightExact, LightInput, LightMap, Screen, UVMaps, ViewThickness, resolve
from .lights import LightArrays, incident, light_arrays, stack_lights
from .model import Model, Prior, Term, prior_from_scene
from .passes import PASSES, PassOptions, SceneInputs, build_buffers, build_inputs, build_light_inputs
from .registry import MODEL_NAMES, make_model, model_options

__all__ = [
    "Buffers", "Screen", "ViewThickness", "UVMaps", "LightMap", "LightExact", "LightInput", "resolve",
    "LightArrays", "light_arrays", "stack_lights", "incident",
    "Model", "Term", "Prior", "prior_from_scene", "make_model", "model_options", "MODEL_NAMES",
    "PASSES", "PassOptions", "SceneInputs", "build_buffers", "build_light_inputs", "build_inputs",
]
