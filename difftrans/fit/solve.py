"""One optimisation: a model fitted from one start on some of a scene's lights.

The pieces every fit shares — the fold's data as one :class:`FitBatch` (:func:`batch`), the objective and its
residual vector in the optimiser's coordinates (:func:`objectives`), and :func:`run_fit`, which
picks the optimiser, moves to its coordinates and back, and routes a linear model through its
image Jacobian (:mod:`difftrans.fit.linear`). The fold loop, the starts and the scores live in
:mod:`difftrans.fit.fitting`; the penalty-weight choice (:mod:`difftrans.fit.regularisation`)
calls :func:`run_fit` too.

``data`` is a :class:`~difftrans.fit.fitting.FitData` (read: ``inputs``, ``fit_lights``,
``targets``, ``halves``, ``weight``, ``film``, ``exposure``, ``light_exposures()``, ``prior``).
Parameters in and out are constrained values; losses are what the optimiser minimises (Σ r² −
offset: :func:`objectives`).
"""

from __future__ import annotations

import time
from functools import lru_cache
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError
from ..render.constraints import (
    box_bounds,
    count_params,
    from_box,
    to_box,
    to_constrained,
    to_unconstrained,
)
from ..render.model import Model
from .losses import encoded_targets, loss_norm, ramp_residuals, residuals
from .optimize import COORDS, lm_loop, resolve_optimizer, run_optimizer

__all__ = ["FitBatch", "objectives", "batch", "cached_batch", "batch_offset", "run_fit", "loss_at", "jacobian_key"]


class FitBatch(NamedTuple):
    """One fold's data for the optimisers (a pytree: the jitted objectives take it whole).

    Attributes:
        buffers: the scene's :class:`~difftrans.render.buffers.Buffers`.
        lights: every fit light's stacked :class:`~difftrans.render.buffers.LightInput` (with the
            model's per-light caches where :func:`cached_batch` filled them).
        target: [L, H, W, 3] the training truth encoded by the loss.
        weight: [L, H, W] per-pixel weights (0 on the lights the fold does not train on).
        exposure: [L] per-light exposures (``lab``) or a scalar.
        film: [H, W] the film alignment of the renders.
        offset: scalar, the loss's constant (the objective is Σ r² − offset).
    """

    buffers: Any
    lights: Any
    target: jax.Array
    weight: jax.Array
    exposure: jax.Array
    film: jax.Array
    offset: jax.Array


def jacobian_key(model: Model) -> tuple:
    """The memo key of a linear model's image Jacobian (:func:`run_fit`'s ``memo``)."""
    return ("image jacobian", model.key)


@lru_cache(maxsize=128)
def objectives(model: Model, loss: str, smoothness: float = 0.0, coords: str = "u"):
    """(objective(x, data), residual_fn(x, data)): the fitting loss of the optimiser's
    coordinates ``x`` (``u``: unconstrained values, ``box``: box coordinates, see
    :mod:`difftrans.render.constraints`) over ``data``, a :class:`FitBatch`, and its residual
    vector: the image residuals over √(the loss's normaliser), the
    terms' regulariser residuals and the ramp smoothness's. ``objective = Σ r² − offset``. The same
    functions (so the same compiled steps) serve every fold."""
    cons = model.constraints
    if coords not in ("u", "box"):
        raise FieldError("coords", f"use 'u' or 'box', got {coords!r}.")

    def params_of(x):
        return to_constrained(cons, x) if coords == "u" else from_box(cons, x)

    def residual_fn(x, data):
        buffers, lights, target, weight, exposure, film = (data.buffers, data.lights, data.target,
                                                           data.weight, data.exposure, data.film)
        p = params_of(x)
        pred = model.render_lights(p, buffers, lights) * film[None, :, :, None]
        r = residuals(pred, target, weight, loss, exposure, encoded=True)
        parts = [r.reshape(-1) / jnp.sqrt(loss_norm(weight, pred.shape, loss)), model.penalty_residuals(p)]
        if smoothness > 0:
            parts.append(np.sqrt(smoothness) * ramp_residuals(p, cons))
        return jnp.concatenate(parts)

    def objective(x, data):
        r = residual_fn(x, data)
        return jnp.sum(r * r) - data.offset

    return objective, residual_fn


@lru_cache(maxsize=256)
def _sum_of_squares(objective):
    """The scale of the optimisers' relative tests: Σ r² = objective + offset (≥ 0)."""
    return lambda x, data: objective(x, data) + data.offset


def batch(data, loss: str, lights) -> FitBatch:
    """The optimiser's ``data`` (see :func:`objectives`) for a fit on ``lights`` (the other
    lights of ``data.fit_lights`` get weight 0, so every subset shares one compiled step); kept
    in ``data.memo`` (when the data has one) per loss and light set."""
    memo = getattr(data, "memo", None)
    key = ("batch", loss, tuple(sorted(set(lights))))
    if memo is not None and key in memo:
        return memo[key]
    on = np.asarray([n in set(lights) for n in data.fit_lights], np.float32)
    weight = on[:, None, None] * np.asarray(data.weight, np.float32)[None]
    exposure = data.light_exposures() if loss == "lab" else np.float32(data.exposure)
    target, offset = encoded_targets(data.targets, loss, jnp.asarray(exposure, jnp.float32),
                                     data.halves, weight)
    stacked = memo.get(("fit lights",)) if memo is not None else None
    if stacked is None:
        stacked = data.inputs.subset(data.fit_lights)
        if memo is not None:
            memo[("fit lights",)] = stacked
    out = FitBatch(data.inputs.buffers, stacked, target, jnp.asarray(weight),
                   jnp.asarray(exposure, jnp.float32), jnp.asarray(data.film), jnp.asarray(offset, jnp.float32))
    if memo is not None:
        memo[key] = out
    return out


def cached_batch(model: Model, data, loss: str, lights) -> FitBatch:
    """:func:`batch` with the fit lights' per-light caches of ``model``'s terms filled in
    (:meth:`~difftrans.render.model.Model.with_light_cache`; computed once per data and term set,
    kept in ``data.memo``). The same tuple as :func:`batch` for a model without such terms."""
    out = batch(data, loss, lights)
    if not model.light_cached:
        return out
    memo = getattr(data, "memo", None)
    key = ("light cache", model.light_cache_key)
    stacked = memo.get(key) if memo is not None else None
    if stacked is None:
        stacked = model.with_light_cache(out.buffers, out.lights)
        if memo is not None:
            memo[key] = stacked
    return out._replace(lights=stacked)


def run_fit(model: Model, data, cfg, lights, p0: dict, desc: str = "fit",
            memo: dict | None = None):
    """(FitResult, fitted params): one optimisation of ``model`` from ``p0`` (constrained values)
    on the training lights ``lights`` of ``data``, with ``cfg``'s loss, optimiser and cap. A
    :attr:`~difftrans.render.model.Model.linear` model under ``lm`` is fitted through its image
    Jacobian (:mod:`difftrans.fit.linear`; computed once per ``memo``)."""
    from . import linear as LIN

    cons = model.constraints
    name = resolve_optimizer(cfg.optimizer, count_params(model.shapes()), model.linear)
    coords = COORDS[name]
    jdata = cached_batch(model, data, cfg.loss, lights)
    box = coords == "box"
    x0 = to_box(cons, p0) if box else to_unconstrained(cons, p0)
    bounds = box_bounds(cons, p0) if box else None
    if name == "lm" and model.linear and cfg.loss in LIN.PER_PIXEL_LOSSES:
        memo = {} if memo is None else memo
        key = jacobian_key(model)
        t0 = time.perf_counter()
        if key not in memo:
            memo[key] = LIN.image_jacobian(model, data)
        jac_s = time.perf_counter() - t0
        linearise, value = LIN.linear_problem(model, memo[key], jdata, cfg.loss, float(cfg.smoothness))
        res = lm_loop(linearise, value, x0, bounds=bounds, offset=float(jdata.offset), steps=cfg.steps,
                      tol=cfg.tol, desc=desc, name="lm")
        res.seconds += jac_s
        res.extra["linear"] = True
        res.extra["jacobian_seconds"] = jac_s
    else:
        objective, residual_fn = objectives(model, cfg.loss, float(cfg.smoothness), coords)
        res = run_optimizer(name, objective, residual_fn, x0, jdata, steps=cfg.steps, lr=cfg.lr,
                            tol=cfg.tol, desc=desc, bounds=bounds, offset=float(jdata.offset),
                            scale_fn=_sum_of_squares(objective))
    if box:
        # projected onto the box: an optimiser's last step may leave a coordinate a rounding
        # error outside it (jaxopt's L-BFGS-B returned −5.6e-14 for a bound at 0), which would
        # make a ramp value negative and the params document invalid
        res.u = jax.tree.map(lambda z, lo, hi: jnp.clip(z, lo, hi), res.u, *bounds)
        return res, from_box(cons, res.u)
    return res, to_constrained(cons, res.u)


def loss_at(model: Model, data, cfg, lights, params: dict) -> float:
    """The fitting loss of ``params`` on the lights ``lights`` (what :func:`run_fit` minimises)."""
    fn = _jitted_objective(model, cfg.loss, float(cfg.smoothness))
    return float(fn(to_box(model.constraints, params), cached_batch(model, data, cfg.loss, lights)))


def batch_offset(data, loss: str, lights) -> float:
    """The constant the ``lab`` loss subtracts on ``lights`` (0 for the other losses)."""
    return float(batch(data, loss, lights).offset)




@lru_cache(maxsize=128)
def _jitted_objective(model: Model, loss: str, smoothness: float):
    return jax.jit(objectives(model, loss, smoothness, "box")[0])
