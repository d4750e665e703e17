"""Penalty weights chosen by cross-validation **within the training lights** (nested: a light the
fit is scored on never takes part in choosing them).

A term's regulariser (:attr:`~difftrans.render.term.Term.penalty`) has its weights as term
options — for the view-dependent table (:mod:`difftrans.render.viewlut`) the smoothness weights
``smooth_nl``, ``smooth_vl``, ``smooth_t``; by convention a penalty weight option is named
``smooth_*``. :func:`choose_weights` fits the model at each point of a small grid of weights on
inner folds of the given training lights, scores each fit on its fold's validation lights, and
returns the weights with the best mean validation score, with every grid point's per-fold scores
(:class:`WeightChoice`, JSON-able through :meth:`WeightChoice.report`).

Interface (to plug into cross-validation by light, :mod:`difftrans.fit.folds`):

* ``lights``: the lights the choice may use — the training lights of the split, or of **one outer
  fold** (then call it once per outer fold, fit that fold with ``choice.apply(model)`` on the same
  lights and score its held-out lights: weights chosen without the scored light);
* ``folds``: the inner folds over ``lights``: ``"loo"`` (leave one light out, the default),
  ``k`` (k folds, light i in fold i mod k, in the order given), or explicit (train names,
  validation names) pairs — e.g. the pairs of :func:`difftrans.fit.folds.make_folds` run on
  ``lights``;
* ``grid``: a sequence of {weight option: value} dicts (default :func:`default_grid`: the model's
  own weights scaled by 0, 0.3, 1, 3, 10);
* ``criterion``: ``loss`` (the default: the fit's own loss on the validation lights, without
  the penalty — for ``lab`` the debiased CIELAB error the score measures) or ``delta_e00`` (plain
  mean ΔE00 of the validation lights against their training renders, not debiased).

Validation targets are the training renders (``data.targets``, ``spp`` samples, or their two
halves: the ``lab`` loss is then debiased). Every fit starts from the same point (the physical
prior, or ``init``, e.g. :func:`~difftrans.render.viewlut.lut_from_model` of a fitted wrap model)
and is an ordinary :func:`~difftrans.fit.solve.run_fit` with the fold's optimiser and stopping
rule, the model rebuilt with the grid point's weights.

Efficiency: the weights change the penalty, never the image, so a linear model's image Jacobian
(:mod:`difftrans.fit.linear`) is computed once for the whole grid (shared through ``memo``).

Conventions: images [L, H, W, 3] linear radiance, ``data.weight`` [H, W] coverage; scores are
means over the validation lights of each fold, then over folds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import jax
import numpy as np

from .. import metrics
from ..errors import FieldError, InputError
from ..render.model import Model, prior_from_scene
from .solve import jacobian_key, loss_at, run_fit

__all__ = ["WeightChoice", "choose_weights", "default_grid", "inner_folds", "weight_options",
           "GRID_FACTORS", "CRITERIA"]

#: the default grid: the model's own weights times these factors
GRID_FACTORS = (0.0, 0.3, 1.0, 3.0, 10.0)
CRITERIA = ("delta_e00", "loss")
_PREFIX = "smooth_"


def weight_options(model: Model) -> dict[str, float]:
    """{option: value} of the penalty weights (``smooth_*`` options) of the model's terms that
    have a regulariser (value > 0: a weight that is off stays off in the default grid)."""
    out = {}
    for t in model.terms:
        for k, v in t.options.items():
            if k.startswith(_PREFIX) and isinstance(v, float) and v > 0:
                out[k] = v
    return out


def default_grid(model: Model, factors=GRID_FACTORS) -> list[dict[str, float]]:
    """The model's penalty weights scaled together by each factor (0 first: no penalty).

    Raises:
        ValueError: the model has no penalty weight.
    """
    base = weight_options(model)
    if not base:
        raise InputError(f"model {model.name}: no term has a penalty weight (a smooth_* option > 0) "
                         "to choose; give a grid.")
    return [{k: float(f) * v for k, v in base.items()} for f in factors]


def inner_folds(lights, folds="loo") -> tuple[tuple[tuple[str, ...], tuple[str, ...]], ...]:
    """(training lights, validation lights) pairs over ``lights``: ``"loo"``, a number of folds
    k ≥ 2 (light i validates in fold i mod k), or explicit pairs (checked: inside ``lights``,
    disjoint, non-empty).

    Raises:
        ValueError: fewer than 2 lights, a bad k, or pairs that leave ``lights``.
    """
    lights = tuple(lights)
    if len(lights) < 2:
        raise FieldError("lights", f"choosing weights by cross-validation needs >= 2 training lights, "
                         f"got {list(lights)}.")
    if isinstance(folds, str):
        if folds != "loo":
            raise FieldError("folds", f"use 'loo', a number of folds >= 2, or (train, validation) "
                             f"pairs, got {folds!r}.")
        folds = len(lights)
    if isinstance(folds, int | np.integer) and not isinstance(folds, bool):
        if folds < 2:
            raise FieldError("folds", f"need >= 2 folds, got {folds}.")
        k = min(int(folds), len(lights))
        return tuple((tuple(n for i, n in enumerate(lights) if i % k != f),
                      tuple(n for i, n in enumerate(lights) if i % k == f)) for f in range(k))
    out = []
    for i, pair in enumerate(folds):
        train, val = (tuple(x) for x in pair)
        outside = (set(train) | set(val)) - set(lights)
        if outside:
            raise FieldError(f"folds[{i}]", f"lights {sorted(outside)} are not among the lights the choice "
                             f"may use {list(lights)} (a scored light must never choose the weights).")
        if not train or not val or set(train) & set(val):
            raise FieldError(f"folds[{i}]", "needs non-empty, disjoint training and validation lights, "
                             f"got {list(train)} / {list(val)}.")
        out.append((train, val))
    if not out:
        raise FieldError("folds", "no fold given.")
    return tuple(out)


@dataclass
class WeightChoice:
    """The chosen penalty weights and the frontier they were chosen on.

    Attributes:
        weights: {option: value} with the best mean validation score.
        criterion: ``delta_e00`` or ``loss``.
        rows: per grid point: ``weights``, ``folds`` (per fold: validation lights, ``loss``,
            ``delta_e00``), the means ``loss`` and ``delta_e00`` and their standard errors over
            folds, ``chosen``.
        folds: the inner (training, validation) pairs.
        lights: the lights the choice used.
        seconds: wall time of all the fits.
    """

    weights: dict
    criterion: str
    rows: list
    folds: tuple
    lights: tuple
    seconds: float = 0.0
    params: list = field(default_factory=list, repr=False)  # per grid point, per fold (constrained)

    def apply(self, model: Model) -> Model:
        """``model`` with its terms rebuilt with the chosen weights."""
        terms = [t.rebuild(**{k: v for k, v in self.weights.items() if k in t.options})
                 for t in model.terms]
        return model.with_terms(terms)

    def report(self) -> dict:
        """A JSON-able record (for report.json)."""
        return {"weights": dict(self.weights), "criterion": self.criterion,
                "lights": list(self.lights), "folds": [[list(a), list(b)] for a, b in self.folds],
                "grid": self.rows, "seconds": self.seconds}

    def markdown(self) -> str:
        """The grid as a markdown table (mean ± standard error over the inner folds)."""
        keys = list(self.rows[0]["weights"])
        head = "| " + " | ".join(keys) + " | validation ΔE00 | validation loss | chosen |"
        rows = [head, "|" + "---|" * (len(keys) + 3)]
        for r in self.rows:
            w = " | ".join(f"{r['weights'][k]:.4g}" for k in keys)
            rows.append(f"| {w} | {r['delta_e00']:.4f} ± {r['delta_e00_sem']:.4f} | "
                        f"{r['loss']:.3e} ± {r['loss_sem']:.1e} | {'**yes**' if r['chosen'] else ''} |")
        return "\n".join(rows) + "\n"


def _unpenalised(model: Model, keys) -> Model:
    return model.with_terms([t.rebuild(**{k: 0.0 for k in keys if k in t.options}) for t in model.terms])


def choose_weights(model: Model, data, cfg, *, lights=None, folds="loo", grid=None,
                   criterion: str = "loss", init: dict | None = None,
                   desc: str = "weights", memo: dict | None = None) -> WeightChoice:
    """Choose the penalty weights of ``model`` by cross-validation over training lights only.

    Args:
        model: a model whose terms have penalty weights (e.g. ``make_model("lut", prior)``).
        data: a :class:`~difftrans.fit.fitting.FitData` (its passes, training renders
            ``targets`` of ``data.train``, ``weight``, ``exposure`` and, when present, ``film``
            and ``prior``).
        cfg: the :class:`~difftrans.fit.fitting.FitConfig` of the fits (optimiser, steps, loss).
        lights: the lights the choice may use (default: the training lights of the scene's
            split; with several outer folds, give the outer fold's training lights).
        folds: inner folds over ``lights`` (see :func:`inner_folds`).
        grid: {weight option: value} dicts (default :func:`default_grid`).
        criterion: ``delta_e00`` or ``loss`` (the mean over folds picks the weights).
        init: the start of every fit (default: the model's physical guess).
        memo: shared with :func:`~difftrans.fit.solve.run_fit` (image Jacobians).

    Raises:
        ValueError: lights outside the training renders, no weights to choose, an unknown
            criterion or grid key.
    """
    if criterion not in CRITERIA:
        raise FieldError("criterion", f"use one of {', '.join(CRITERIA)}, got {criterion!r}.")
    names = tuple(data.fit_lights)
    folds_of_data = getattr(data, "folds", None)
    if lights is None:
        if folds_of_data is not None and len(folds_of_data) > 1:
            raise FieldError("lights", "the data has several outer folds, and every light is scored in "
                             "one of them; give the outer fold's training lights (nested CV).")
        lights = names
    lights = tuple(lights)
    unknown = set(lights) - set(names)
    if unknown:
        raise FieldError("lights", f"{sorted(unknown)} have no training render (training lights: {list(names)}).")
    pairs = inner_folds(lights, folds)
    grid = [dict(g) for g in (grid if grid is not None else default_grid(model))]
    if not grid:
        raise FieldError("grid", "no weights to try.")
    keys = tuple(grid[0])
    allowed = {k for t in model.terms for k in t.options if k.startswith(_PREFIX)}
    for i, g in enumerate(grid):
        if tuple(g) != keys:
            raise FieldError(f"grid[{i}]", f"every point must set the same options {list(keys)}, got {list(g)}.")
        bad = set(g) - allowed
        if bad:
            raise FieldError(f"grid[{i}]", f"{sorted(bad)} are not penalty weights of model {model.name} "
                             f"(its smooth_* options: {sorted(allowed)}).")
        if any(not np.isfinite(v) or v < 0 for v in g.values()):
            raise FieldError(f"grid[{i}]", f"weights must be finite and >= 0, got {g}.")

    prior = getattr(data, "prior", None) or prior_from_scene(data.scene)
    model0 = _unpenalised(model, keys)
    p0 = init if init is not None else model0.init(prior)
    memo = {} if memo is None else memo
    weight = np.asarray(data.weight, np.float32)
    film = np.asarray(data.film, np.float32)
    targets = np.asarray(data.targets)
    t0 = time.perf_counter()
    rows, params = [], []
    for gi, g in enumerate(grid):
        mg = _weighted(model, g)
        # the penalty weights leave the image alone: every grid point shares one image Jacobian
        if jacobian_key(model0) in memo:
            memo.setdefault(jacobian_key(mg), memo[jacobian_key(model0)])
        fold_rows, fold_params = [], []
        for fi, (train, val) in enumerate(pairs):
            res, p = run_fit(mg, data, cfg, train, p0, desc=f"{desc} {gi + 1}/{len(grid)} fold {fi + 1}/{len(pairs)}",
                             memo=memo)
            if jacobian_key(mg) in memo:
                memo.setdefault(jacobian_key(model0), memo[jacobian_key(mg)])
            images = np.asarray(_renderer(model0)(p, data.inputs.buffers, data.inputs.subset(val)))
            images = images * film[None, :, :, None]
            loss = loss_at(model0, data, cfg, val, p)
            de = float(np.mean([metrics.score(img, targets[names.index(n)], weight)["delta_e00_mean"]
                                for img, n in zip(images, val, strict=True)]))
            fold_rows.append({"validation": list(val), "loss": loss, "delta_e00": de,
                              "steps": int(res.steps), "status": res.status})
            fold_params.append(p)
        rows.append({"weights": dict(g), "folds": fold_rows} | _means(fold_rows))
        params.append(fold_params)
    best = int(np.argmin([r[criterion] for r in rows]))
    for i, r in enumerate(rows):
        r["chosen"] = i == best
    return WeightChoice(weights=dict(grid[best]), criterion=criterion, rows=rows, folds=pairs,
                        lights=lights, seconds=time.perf_counter() - t0, params=params)


@lru_cache(maxsize=32)
def _renderer(model: Model):
    return jax.jit(model.render_lights)


def _weighted(model: Model, weights: dict) -> Model:
    return model.with_terms([t.rebuild(**{k: v for k, v in weights.items() if k in t.options})
                             for t in model.terms])


def _means(fold_rows: list[dict]) -> dict:
    out = {}
    for k in ("loss", "delta_e00"):
        v = np.asarray([r[k] for r in fold_rows], float)
        out[k] = float(v.mean())
        out[f"{k}_sem"] = float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0
    return out
