"""The pure-JAX model layer: buffers as pytrees, lookups, kernels, constraints, one module per
term kind, and the model registry. Nothing here imports Mitsuba or the fitter; the passes that
fill the buffers are :mod:`difftrans.passes`.
"""

from .buffers import (
    Buffers,
    LightExact,
    LightInput,
    LightMap,
    Screen,
    UVMaps,
    ViewThickness,
    resolve,
)
from .constraints import (
    Bounded,
    Constraint,
    MonotoneDecreasing,
    MonotoneIncreasing,
    Positive,
    Real,
    Simplex,
    Unit,
    count_params,
    to_constrained,
    to_unconstrained,
)
from .lights import LightArrays, incident, light_arrays, stack_lights
from .model import Model, Prior, Term, prior_from_scene
from .registry import (
    KINDS,
    MODEL_NAMES,
    MODELS,
    kind,
    kinds,
    make_model,
    model_options,
    parse_model_options,
)
from .term import GLNeeds, Option, Param, TermKind

__all__ = ["Buffers", "Screen", "ViewThickness", "UVMaps", "LightMap", "LightExact", "LightInput",
           "resolve", "LightArrays", "light_arrays", "stack_lights", "incident", "Model", "Term",
           "Prior", "prior_from_scene", "make_model", "model_options", "parse_model_options",
           "MODEL_NAMES", "MODELS", "Constraint", "Real", "Positive", "Unit", "Bounded",
           "MonotoneDecreasing", "MonotoneIncreasing", "Simplex", "to_constrained",
           "to_unconstrained", "count_params", "Option", "Param", "GLNeeds", "TermKind",
           "kind", "kinds", "KINDS"]
