"""The ``params.json`` document: written by the fitter, read by the exporter — one module for both.

Format ``difftrans-params`` version 1: ``model`` and ``options`` (enough for ``make_model(name,
**options)``), ``terms`` (each term's options, checked against the rebuilt model), ``params``
(``"term.field"`` -> nested lists in physical units), ``eta`` and ``boundary`` (the known, never
fitted, boundary optics), ``units`` (lengths must be mm) and provenance (scene, material,
versions). :func:`params_document` writes it; :func:`load_params` / :func:`parse_params` read and
validate it back into a (Model, params) pair.

Every problem found on reading is a :class:`~difftrans.errors.FieldError` (a ValueError) whose
message starts with the offending field (``params['wrap.wrap']: ...``), raised before anything
is computed from the file, so an exporter can validate first and write nothing on error. Values
are checked by each parameter's own constraint
(:meth:`~difftrans.render.constraints.Constraint.check`) and shapes against the parameters the
term declares (:class:`~difftrans.render.term.Param`), without calling ``init``.

Conventions: parameter arrays come back as float32 JAX arrays in the term's NamedTuple, exactly
as ``model.init`` lays them out; lengths in mm, coefficients in mm⁻¹, variances in mm².
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import FieldError
from .materials import ETA_MAX

PARAMS_FORMAT = "difftrans-params"
PARAMS_VERSION = 1
BOUNDARY_TYPES = ("index_matched", "rough_dielectric")
UNITS = {"length": "mm", "sigma": "1/mm", "variance": "mm^2", "radiance": "linear"}

__all__ = ["PARAMS_FORMAT", "PARAMS_VERSION", "BOUNDARY_TYPES", "LoadedParams", "load_params",
           "parse_params", "params_document", "params_document_for", "flatten_params"]


def flatten_params(params) -> dict[str, list]:
    """{"term.field": nested lists} in physical units (the document's ``params`` layout)."""
    out = {}
    for term, p in params.items():
        fields = p._asdict() if hasattr(p, "_asdict") else {"value": p}
        for k, v in fields.items():
            out[f"{term}.{k}"] = np.asarray(v).tolist()
    return out


def _jsonable(d: dict) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}


def params_document(model, params: dict, *, eta: float = 1.3, boundary: dict | None = None,
                    scene: str = "", scene_hash: str = "", material: dict | None = None,
                    versions: dict | None = None) -> dict:
    """The params.json content for a model and its (constrained) parameters.

    Args:
        boundary: ``{"type": index_matched|rough_dielectric, "eta": ..., "roughness": ...}``.
        material: the scene's medium (provenance only).
        versions: library versions (provenance only).
    """
    doc = {"format": PARAMS_FORMAT, "version": PARAMS_VERSION, "model": model.name,
           "options": _jsonable(model.options),
           "terms": {t.name: _jsonable(t.options) for t in model.terms},
           "params": flatten_params(params), "scene": scene, "scene_hash": scene_hash}
    if material is not None:
        doc["material"] = material
    doc.update({"eta": float(eta),
                "boundary": boundary or {"type": "index_matched", "eta": None, "roughness": 0.3},
                "units": dict(UNITS), "versions": versions or {}})
    return doc


def params_document_for(model, params: dict, *, eta: float = 1.3, boundary: str = "index_matched",
                        roughness: float = 0.3, scene: str = "", scene_hash: str = "") -> dict:
    """:func:`params_document` for a model built in memory (e.g. ``model.init(prior)``
    perturbed): for tests and for exporting hand-made parameters."""
    return params_document(model, params, eta=eta, scene=scene, scene_hash=scene_hash,
                           boundary={"type": boundary, "eta": None, "roughness": float(roughness)})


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
        return self.model.term(name)


def load_params(path: str) -> LoadedParams:
    """Read and validate ``params.json``; rebuild the model and its parameter pytree.

    Raises:
        FieldError: unreadable JSON, another format or version, a missing/extra field, a wrong
            shape, a non-finite or out-of-range value, an unknown model or option; the message
            names the field.
    """
    try:
        with open(path) as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise FieldError("params", f"no such file {path!r}.") from None
    except (OSError, ValueError, RecursionError) as exc:
        # ValueError: json.JSONDecodeError, UnicodeDecodeError (a binary file), an integer
        # literal past Python's digit limit; RecursionError: nesting deeper than the parser's stack
        raise FieldError("params", f"{path!r} is not readable JSON ({exc}); give the params.json "
                         "that `difftrans fit` wrote.") from None
    return parse_params(doc, path=str(path))


def _require(doc: dict, key: str, kind, what: str):
    if key not in doc:
        raise FieldError(key, f"missing field (a {PARAMS_FORMAT} v{PARAMS_VERSION} document "
                         f"needs {what}).")
    if not isinstance(doc[key], kind):
        raise FieldError(key, f"expected {what}, got {type(doc[key]).__name__}.")
    return doc[key]


def _has_bool(v) -> bool:
    """Whether a JSON value (number or nested lists) holds a boolean (NumPy reads true as 1.0)."""
    if isinstance(v, bool):
        return True
    return isinstance(v, list | tuple) and any(_has_bool(x) for x in v)


def _same(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b or a == b
    if isinstance(a, int | float) and isinstance(b, int | float):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def parse_params(doc: Any, path: str = "") -> LoadedParams:
    """Validate an in-memory params document (see :func:`load_params`)."""
    import jax.numpy as jnp

    from .render.registry import make_model

    if not isinstance(doc, dict):
        raise FieldError("params", f"expected a JSON object, got {type(doc).__name__}.")
    fmt = doc.get("format")
    if fmt != PARAMS_FORMAT:
        raise FieldError("format", f"expected {PARAMS_FORMAT!r} (a difftrans params.json), got {fmt!r}.")
    version = doc.get("version")
    if version != PARAMS_VERSION:
        raise FieldError("version", f"this exporter reads {PARAMS_FORMAT} version {PARAMS_VERSION}, "
                         f"got {version!r}; re-run `difftrans fit` with this difftrans version.")
    name = _require(doc, "model", str, "the model name")
    options = _require(doc, "options", dict, "the model options (an object)")
    terms = _require(doc, "terms", dict, "each term's options (an object)")
    flat = _require(doc, "params", dict, "the parameters (an object of 'term.field' lists)")
    eta = _require(doc, "eta", int | float, "the boundary index of refraction (a number)")
    if isinstance(eta, bool) or not math.isfinite(eta) or not 1.0 <= eta <= ETA_MAX:
        raise FieldError("eta", f"expected a relative index of refraction in [1, {ETA_MAX:g}] "
                         f"(a scene's bounds), got {eta!r}.")
    boundary = _require(doc, "boundary", dict, "the boundary optics (an object)")
    btype = boundary.get("type")
    if btype not in BOUNDARY_TYPES:
        raise FieldError("boundary.type", f"use one of {BOUNDARY_TYPES}, got {btype!r}.")
    rough = boundary.get("roughness", 0.3)
    if isinstance(rough, bool) or not isinstance(rough, int | float) or not 0.0 < rough <= 1.0:
        raise FieldError("boundary.roughness", f"expected a GGX alpha in (0, 1] (a scene's bounds), "
                         f"got {rough!r}.")
    units = _require(doc, "units", dict, "the units (an object)")
    if units.get("length") != "mm":
        raise FieldError("units.length", f"the exporter's constants are in mm, got {units.get('length')!r}.")

    try:
        model = make_model(name, **options)
    except (ValueError, TypeError) as exc:
        if isinstance(exc, FieldError) and exc.field == "model":
            raise exc from None
        raise FieldError("options", str(exc)) from None

    expected_terms = [t.name for t in model.terms]
    extra = sorted(set(terms) - set(expected_terms))
    if extra:
        raise FieldError("terms", f"unexpected term(s) {', '.join(extra)} for model {name!r} "
                         f"(it has {', '.join(expected_terms)}).")
    for t in model.terms:
        if t.name not in terms:
            raise FieldError(f"terms.{t.name}", f"missing (model {name!r} has terms "
                             f"{', '.join(expected_terms)}).")
        got = terms[t.name]
        if not isinstance(got, dict):
            raise FieldError(f"terms.{t.name}", f"expected an object of options, got {type(got).__name__}.")
        for k, v in t.options.items():
            want = list(v) if isinstance(v, tuple) else v
            if k not in got:
                raise FieldError(f"terms.{t.name}.{k}", f"missing (the rebuilt model has {k} = {want!r}).")
            if not _same(got[k], want):
                raise FieldError(f"terms.{t.name}.{k}", f"{got[k]!r} does not match the model rebuilt "
                                 f"from 'options' ({want!r}); the document is inconsistent.")

    params = {}
    seen = set()
    for t in model.terms:
        fields = t.fields()
        values = {}
        for fname, spec in fields.items():
            key = f"{t.name}.{fname}"
            if key not in flat:
                raise FieldError(f"params[{key!r}]", f"missing (term {t.name} needs fields "
                                 f"{', '.join(fields)}).")
            seen.add(key)
            if _has_bool(flat[key]):
                raise FieldError(f"params[{key!r}]", "expected numbers, got true/false; write the "
                                 "values as numbers (a fitted parameter is never a boolean).")
            try:
                arr = np.asarray(flat[key], dtype=np.float64)
            except (TypeError, ValueError):
                raise FieldError(f"params[{key!r}]", "expected a (nested) list of numbers.") from None
            with np.errstate(over="ignore"):
                wide = np.isfinite(arr) & ~np.isfinite(arr.astype(np.float32))
            if wide.any():
                raise FieldError(f"params[{key!r}]", f"value {arr[wide].flat[0]:g} overflows float32 "
                                 "(|x| > 3.4e38), the precision every shader and texture stores.")
            want = tuple(spec.shape)
            if arr.size == 0 and int(np.prod(want)) == 0:  # JSON keeps no shape of an empty array
                arr = arr.reshape(want)
            if arr.shape != want:
                raise FieldError(f"params[{key!r}]", f"expected shape {list(want)}, got {list(arr.shape)}.")
            problem = spec.constraint.check(arr)
            if problem:
                raise FieldError(f"params[{key!r}]", problem)
            values[fname] = jnp.asarray(arr, jnp.float32)
        params[t.name] = type(t.params)(**values)
    unknown = sorted(set(flat) - seen)
    if unknown:
        raise FieldError(f"params[{unknown[0]!r}]", f"not a field of model {name!r} "
                         f"(expected {', '.join(sorted(seen))}).")
    return LoadedParams(doc=doc, model=model, params=params, eta=float(eta),
                        specular=btype == "rough_dielectric", roughness=float(rough), path=path,
                        flat={k: np.asarray(v, np.float64) for k, v in flat.items()})
