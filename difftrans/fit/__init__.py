"""Fitting and scoring: losses, constraint transforms, optimisers, model selection, reports.

Names are loaded lazily (PEP 562) so that :mod:`difftrans.render` can use
:mod:`difftrans.fit.transforms` without importing the fitter (which imports the models).
"""

from importlib import import_module

_EXPORTS = {
    "FitConfig": "fitting", "FitData": "fitting", "ModelFit": "fitting", "fit_model": "fitting",
    "prepare_data": "fitting", "LOSSES": "losses", "image_loss": "losses",
    "OPTIMIZERS": "optimize", "FitResult": "optimize",
    "FitOutcome": "report", "fit_scene": "report", "params_document": "report",
    "write_outputs": "report",
    "Selection": "selection", "candidates": "selection", "select": "selection",
    "Constraint": "transforms", "Real": "transforms", "Positive": "transforms", "Unit": "transforms",
    "Bounded": "transforms", "MonotoneDecreasing": "transforms",
    "MonotoneIncreasing": "transforms", "Simplex": "transforms", "to_constrained": "transforms",
    "to_unconstrained": "transforms",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
