"""Read a fitted ``params.json`` back: validate it and rebuild the (Model, params) pair.

The file is the ``difftrans-params`` version-1 document that :func:`difftrans.fit.report.
params_document` writes: ``model`` and ``options`` (enough for ``make_model(name, **options)``),
``terms`` (each term's options, checked against the rebuilt model), ``params`` (``"term.field"`` ->
nested lists in physical units), ``eta`` and ``boundary`` (the known, never fitted, boundary
optics), ``units`` (lengths must be mm) and provenance (scene, versions).

Every problem is a :class:`ValueError` whose message starts with the offending field
(``params['wrap.wrap']: ...``), raised before anything is computed from the file, so an exporter
can validate first and write nothing on error.

Conventions: parameter arrays come back as float32 JAX arrays in the term's NamedTuple, exactly
as ``model.init`` lays them out; lengths in mm, coefficients in mm⁻¹, variances in mm².
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import difftrans.render  # noqa: F401  (first: difftrans.fit.transforms imports difftrans.render)
from difftrans.fit.transforms import (
    Bounded,
    MonotoneDecreasing,
    MonotoneIncreasing,
    Positive,
    Simplex,
)

PARAMS_FORMAT = "difftrans-params"
PARAMS_VERSION = 1
BOUNDARY_TYPES = ("index_matched", "rough_dielectric")

__all__ = ["PARAMS_FORMAT", "PARAMS_VERSION", "LoadedParams", "load_params", "parse_params",
           "params_document_for"]


@dataclass(frozen=True)
class LoadedParams:
    """A validated params document and the model it describes.

    Attributes:
        doc: the document as read (a dict).
        model: ``make_model(doc["model"], **doc["options"])``.
        params: {term name: NamedTuple of float32 arrays}, ready for ``model(params, ...)``.
        eta: boundary index of refraction (Fresnel terms and the specular lobe).
        specular: whether the boundary is a rough dielectric (every model adds GGX reflection).
        roughness: GGX α of that boundary.
        path: where it was read from ("" when built in memory).
    """

    doc: dict
    model: Any
    params: dict
    eta: float
    specular: bool
    roughness: float
    path: str = ""
    flat: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def pair(self) -> tuple:
        """(model, params), ready for ``model(params, buffers, light)``."""
        return self.model, self.params

    def term(self, name: str):
        for t in self.model.terms:
            if t.name == name:
                return t
        raise KeyError(name)


def load_params(path: str) -> LoadedParams:
    """Read and validate ``params.json``; rebuild the model and its parameter pytree.

    Raises:
        ValueError: unreadable JSON, another format or version, a missing/extra field, a wrong
            shape, a non-finite or out-of-range value, an unknown model or option; the message
            names the field.
    """
    try:
        with open(path) as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"params: no such file {path!r}.") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"params: {path!r} is not readable JSON ({exc}).") from None
    return parse_params(doc, path=str(path))


def _require(doc: dict, key: str, kind, what: str):
    if key not in doc:
        raise ValueError(f"{key}: missing field (a {PARAMS_FORMAT} v{PARAMS_VERSION} document "
                         f"needs {what}).")
    if not isinstance(doc[key], kind):
        raise ValueError(f"{key}: expected {what}, got {type(doc[key]).__name__}.")
    return doc[key]


def _same(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b or a == b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _check_range(key: str, value: np.ndarray, cons):
    if not np.all(np.isfinite(value)):
        raise ValueError(f"params[{key!r}]: non-finite value(s) {value.tolist()}.")
    if isinstance(cons, Positive | MonotoneDecreasing | MonotoneIncreasing | Simplex | Bounded):
        lo = cons.lo if isinstance(cons, Bounded) else 0.0
        if np.any(value < lo):
            raise ValueError(f"params[{key!r}]: values must be >= {lo}, got min {value.min():g}.")
    if isinstance(cons, Bounded) and np.any(value > cons.hi):
        raise ValueError(f"params[{key!r}]: values must be <= {cons.hi}, got max {value.max():g}.")
    if isinstance(cons, Positive) and cons.floor > 0 and np.any(value <= 0):
        raise ValueError(f"params[{key!r}]: a width must be > 0, got min {value.min():g}.")
    if isinstance(cons, Simplex) and value.size:
        sums = value.sum(axis=0)
        if not np.allclose(sums, 1.0, atol=1e-3):
            raise ValueError(f"params[{key!r}]: mixture weights must sum to 1 along axis 0, "
                             f"got {np.round(sums, 6).tolist()}.")


def parse_params(doc: Any, path: str = "") -> LoadedParams:
    """Validate an in-memory params document (see :func:`load_params`)."""
    import jax.numpy as jnp

    from difftrans.materials import preset
    from difftrans.render.model import Prior
    from difftrans.render.registry import make_model

    if not isinstance(doc, dict):
        raise ValueError(f"params: expected a JSON object, got {type(doc).__name__}.")
    fmt = doc.get("format")
    if fmt != PARAMS_FORMAT:
        raise ValueError(f"format: expected {PARAMS_FORMAT!r} (a difftrans params.json), got {fmt!r}.")
    version = doc.get("version")
    if version != PARAMS_VERSION:
        raise ValueError(f"version: this exporter reads {PARAMS_FORMAT} version {PARAMS_VERSION}, "
                         f"got {version!r}; re-run `difftrans fit` with this difftrans version.")
    name = _require(doc, "model", str, "the model name")
    options = _require(doc, "options", dict, "the model options (an object)")
    terms = _require(doc, "terms", dict, "each term's options (an object)")
    flat = _require(doc, "params", dict, "the parameters (an object of 'term.field' lists)")
    eta = _require(doc, "eta", int | float, "the boundary index of refraction (a number)")
    if isinstance(eta, bool) or not math.isfinite(eta) or eta < 1.0:
        raise ValueError(f"eta: expected a relative index of refraction >= 1, got {eta!r}.")
    boundary = _require(doc, "boundary", dict, "the boundary optics (an object)")
    btype = boundary.get("type")
    if btype not in BOUNDARY_TYPES:
        raise ValueError(f"boundary.type: use one of {BOUNDARY_TYPES}, got {btype!r}.")
    rough = boundary.get("roughness", 0.3)
    if btype == "rough_dielectric" and (not isinstance(rough, int | float) or not rough > 0):
        raise ValueError(f"boundary.roughness: a rough dielectric needs a GGX alpha > 0, got {rough!r}.")
    units = _require(doc, "units", dict, "the units (an object)")
    if units.get("length") != "mm":
        raise ValueError(f"units.length: the exporter's constants are in mm, got {units.get('length')!r}.")

    try:
        model = make_model(name, **options)
    except (ValueError, TypeError) as exc:
        msg = str(exc)
        raise ValueError(msg if msg.startswith("model:") else f"options: {msg}") from None

    expected_terms = [t.name for t in model.terms]
    extra = sorted(set(terms) - set(expected_terms))
    if extra:
        raise ValueError(f"terms: unexpected term(s) {', '.join(extra)} for model {name!r} "
                         f"(it has {', '.join(expected_terms)}).")
    for t in model.terms:
        if t.name not in terms:
            raise ValueError(f"terms.{t.name}: missing (model {name!r} has terms "
                             f"{', '.join(expected_terms)}).")
        got = terms[t.name]
        if not isinstance(got, dict):
            raise ValueError(f"terms.{t.name}: expected an object of options, got {type(got).__name__}.")
        for k, v in t.options.items():
            want = list(v) if isinstance(v, tuple) else v
            if k not in got:
                raise ValueError(f"terms.{t.name}.{k}: missing (the rebuilt model has {k} = {want!r}).")
            if not _same(got[k], want):
                raise ValueError(f"terms.{t.name}.{k}: {got[k]!r} does not match the model rebuilt "
                                 f"from 'options' ({want!r}); the document is inconsistent.")

    template = model.init(Prior(material=preset("skin1")))
    params = {}
    seen = set()
    for t in model.terms:
        tmpl = template[t.name]
        cons = t.constraints
        values = {}
        for fname in tmpl._fields:
            key = f"{t.name}.{fname}"
            if key not in flat:
                raise ValueError(f"params[{key!r}]: missing (term {t.name} needs fields "
                                 f"{', '.join(tmpl._fields)}).")
            seen.add(key)
            try:
                arr = np.asarray(flat[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"params[{key!r}]: expected a (nested) list of numbers.") from None
            want = tuple(np.shape(getattr(tmpl, fname)))
            if arr.shape != want:
                raise ValueError(f"params[{key!r}]: expected shape {list(want)}, got {list(arr.shape)}.")
            _check_range(key, arr, getattr(cons, fname))
            values[fname] = jnp.asarray(arr, jnp.float32)
        params[t.name] = type(tmpl)(**values)
    unknown = sorted(set(flat) - seen)
    if unknown:
        raise ValueError(f"params[{unknown[0]!r}]: not a field of model {name!r} "
                         f"(expected {', '.join(sorted(seen))}).")
    return LoadedParams(doc=doc, model=model, params=params, eta=float(eta),
                        specular=btype == "rough_dielectric", roughness=float(rough), path=path,
                        flat={k: np.asarray(v, np.float64) for k, v in flat.items()})


def params_document_for(model, params: dict, *, eta: float = 1.3, boundary: str = "index_matched",
                        roughness: float = 0.3, scene: str = "", scene_hash: str = "") -> dict:
    """A params document (the ``params.json`` layout) for a model and parameters built in
    memory, e.g. ``model.init(prior)`` perturbed: for tests and for exporting hand-made params."""
    def jsonable(d):
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    # the layout of difftrans.fit.fitting.flatten_params (without importing the fitter)
    flat = {f"{term}.{k}": np.asarray(v).tolist() for term, p in params.items()
            for k, v in p._asdict().items()}

    return {"format": PARAMS_FORMAT, "version": PARAMS_VERSION, "model": model.name,
            "options": jsonable(model.options),
            "terms": {t.name: jsonable(t.options) for t in model.terms},
            "params": flat, "scene": scene, "scene_hash": scene_hash,
            "eta": float(eta), "boundary": {"type": boundary, "eta": None, "roughness": float(roughness)},
            "units": {"length": "mm", "sigma": "1/mm", "variance": "mm^2", "radiance": "linear"},
            "versions": {}}
