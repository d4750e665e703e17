"""G-buffers and the differentiable JAX image models of the real-time tricks.

Names are loaded lazily (PEP 562), so that importing one submodule (e.g. ``numerics``) does not
import every model, and :mod:`difftrans.fit.transforms` and the models can use each other.
"""

from importlib import import_module

_EXPORTS = {
    "Buffers": "buffers", "Screen": "buffers", "ViewThickness": "buffers", "UVMaps": "buffers",
    "LightMap": "buffers", "LightExact": "buffers", "LightInput": "buffers", "resolve": "buffers",
    "LightArrays": "lights", "light_arrays": "lights", "stack_lights": "lights", "incident": "lights",
    "Model": "model", "Term": "model", "Prior": "model", "prior_from_scene": "model",
    "make_model": "registry", "model_options": "registry", "MODEL_NAMES": "registry",
    "PASSES": "passes", "PassOptions": "passes", "SceneInputs": "passes", "build_buffers": "passes",
    "build_light_inputs": "passes", "build_inputs": "passes",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
