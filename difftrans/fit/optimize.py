"""Optimisers: projected Levenberg–Marquardt and L-BFGS-B in box coordinates (the defaults), optax
Adam and jaxopt L-BFGS over unconstrained parameters.

Coordinates. ``lm`` and ``lbfgsb`` move the parameters' **box coordinates** (each leaf linear in
its values, with elementwise bounds: :mod:`difftrans.render.constraints`); ``adam`` and ``lbfgs``
move the unconstrained values ``u`` (softplus, sigmoid, … of the bounds). The fitter
(:func:`difftrans.fit.fitting.objectives`) builds the objective in the coordinates the optimiser
names (:data:`COORDS`). In box coordinates a switched-off amplitude sits exactly on its bound
(0), so a family fitted from its parent (:mod:`difftrans.render.nesting`) can leave it where the
data ask and stay there where they do not, and the image is linear in every table entry, ramp
knot and colour, which a Gauss–Newton step solves in one go.

* ``lm`` (:func:`levenberg_marquardt`): Gauss–Newton on the residual vector with Marquardt's
  diagonal damping (scale-free), bounds by projection with an active set (the coordinates on a
  bound whose gradient pushes outward stay fixed; Kanzow, Yamashita & Fukushima 2004), the gain
  ratio's damping update (Nielsen 1999). Each iteration linearises once (the Jacobian by forward
  mode, one column per coordinate: :data:`LM_MAX_PARAMS` bounds its cost).
* ``lbfgsb``: jaxopt's L-BFGS-B (zoom line search) on the objective, the bounds native.
* ``auto`` (the default): ``lm`` for models of at most :data:`LM_MAX_PARAMS` coordinates, else
  ``lbfgsb``.
* ``adam`` (optax): a fixed warm-up of :data:`ADAM_WARMUP` steps to the learning rate, then
  constant; the rate halves when the loss stops falling (optax's ``reduce_on_plateau``), so the
  step budget is a cap, never a schedule length.
* ``lbfgs``: jaxopt L-BFGS over unconstrained values.

**Stopping is a convergence test, the budget is a cap.** ``converged`` when the loss's relative
decrease over the last ``patience`` iterations is at most ``tol`` *and* the first-order measure
says no descent is left: for ``lm`` the Gauss–Newton decrement (the decrease the undamped step
predicts, relative to the sum of squares), for ``lbfgsb`` and ``lbfgs`` the (projected) gradient
norm relative to the loss, for ``adam`` the plateau's learning-rate scale having fallen to
:data:`ADAM_MIN_SCALE`; ``budget`` when the cap is reached first; ``diverged`` on a non-finite
loss, or when the loss has stayed above :data:`DIVERGE_FACTOR` × the best for
:func:`diverge_patience` steps, or ends that far above it. Every optimiser returns the **best
iterate it evaluated** (so never one above its start).

Relative tests use the sum of squares S (≥ 0) as the scale, not the loss itself: the debiased
``lab`` loss subtracts the reference's noise and may be near 0 or below it.

Each runner jits its steps once per objective (``FitResult.compiles`` counts the traces made
during the fit: 1 or a few for a first fit, 0 when another fold compiled them; more would be a
retrace) and loops in Python so it can stop and record the loss curve.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax

from ..errors import FieldError

__all__ = ["FitResult", "OPTIMIZERS", "COORDS", "adam", "lbfgs", "lbfgsb", "levenberg_marquardt", "lm_loop",
           "run_optimizer", "resolve_optimizer", "DIVERGE_FACTOR", "diverge_patience",
           "LM_MAX_PARAMS", "ADAM_WARMUP", "ADAM_MIN_SCALE", "GTOL"]

OPTIMIZERS = ("auto", "lm", "lbfgsb", "adam", "lbfgs")
#: the coordinates each optimiser moves: ``box`` (linear, bounded) or ``u`` (unconstrained)
COORDS = {"lm": "box", "lbfgsb": "box", "adam": "u", "lbfgs": "u"}
#: a loss this many times the best one so far counts as running away (see the module docstring)
DIVERGE_FACTOR = 1.5
#: ``auto`` uses ``lm`` up to this many coordinates, ``lbfgsb`` above. Measured on this 2-core
#: machine (benchmarks/fit_convergence.py, skin sphere, 32² fit view, 6–7 training lights): an
#: ``lm`` iteration costs one forward-mode column per coordinate, so the 6-parameter wrap
#: converges in ~10 iterations of a few ms while the 384-entry table's Jacobian (27 k residuals ×
#: 384) makes an iteration about as costly as 100 L-BFGS-B steps
LM_MAX_PARAMS = 96
#: Adam's warm-up steps (fixed: never a share of the budget)
ADAM_WARMUP = 10
#: Adam stops when its plateau scale has halved down to this
ADAM_MIN_SCALE = 1.0 / 64.0
#: the first-order convergence measure must be at most this (relative; see the module docstring)
GTOL = 1e-5


def diverge_patience(steps: int) -> int:
    """Steps the loss may stay above DIVERGE_FACTOR × best before the fit counts as diverged."""
    return max(10, min(steps // 10, 50))


@dataclass
class FitResult:
    """Outcome of one optimisation.

    Attributes:
        u: the returned coordinates (pytree; box or unconstrained, see ``coords``).
        losses: [iterations + 1] objective values, the start first.
        steps: iterations taken.
        converged: whether the convergence test stopped it (False: budget or diverged).
        seconds: wall time of the loop (compilation included; see ``compile_seconds``).
        compile_seconds: time of the first (compiling) step.
        compiles: traces of the jitted step made during this fit (the most of any one kernel:
            1 on a first fit, 0 when an earlier fit compiled it; more is a retrace).
        optimizer: the optimiser that ran (``auto`` resolved).
        coords: ``box`` or ``u``.
        status: ``converged`` | ``budget`` | ``diverged``.
        best_step: index into ``losses`` of the returned iterate.
        reason: why it stopped, in words.
        extra: optimiser details (``lm``: damping, Jacobians; ``start``: which start).
    """

    u: object
    losses: np.ndarray
    steps: int
    converged: bool
    seconds: float
    compile_seconds: float
    compiles: int
    optimizer: str = "adam"
    extra: dict = field(default_factory=dict)
    status: str = "converged"
    best_step: int = 0
    reason: str = ""
    coords: str = "u"

    @property
    def diverged(self) -> bool:
        return self.status == "diverged"

    @property
    def best_loss(self) -> float:
        return float(self.losses[self.best_step]) if len(self.losses) else float("nan")

    @property
    def start_loss(self) -> float:
        return float(self.losses[0]) if len(self.losses) else float("nan")


def _check_steps(steps):
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
        raise FieldError("steps", f"the step budget must be a whole number >= 1, got {steps!r}.")


def _stalled(scales: list[float], tol: float, patience: int) -> bool:
    """The relative decrease of the best sum of squares over the last ``patience`` iterations is at
    most ``tol``."""
    if len(scales) <= patience:
        return False
    old, new = min(scales[:-patience]), min(scales)
    return old - new <= tol * max(abs(old), 1e-30)


def _strong(tree):
    """Drop JAX's weak types (Python-scalar origin) so the jitted update sees the same input
    types on its first and later calls (jaxopt's initial states contain weak-typed scalars)."""
    def strong(x):
        if isinstance(x, bool):
            return x
        if isinstance(x, int | float):
            return jnp.asarray(x, jnp.float32)
        return x.astype(x.dtype) if hasattr(x, "astype") else x

    return jax.tree.map(strong, tree)


def _progress(total, desc):
    from tqdm.auto import tqdm
    return tqdm(total=total, desc=desc, disable=None, leave=False, unit="step")


class _Counted:
    """A function that counts its traces, with its jitted form."""

    def __init__(self, fn):
        self.fn, self.traces = fn, 0
        self.jitted = jax.jit(self)

    def __call__(self, *args):
        self.traces += 1
        return self.fn(*args)


def _floor(scales: list[float], best: int) -> float:
    """The scale divergence is judged against: the best iterate's sum of squares, floored at
    1e-6 × the start's (near an exact fit, rounding noise must not count as running away)."""
    return max(scales[best], 1e-6 * scales[0], 1e-30)


def _loop(step, x0, state0, data, *, steps: int, tol: float, patience: int, desc: str, name: str,
          coords: str, unravel=lambda x: x) -> FitResult:
    """The loop of the stepping optimisers (adam, lbfgs, lbfgsb). ``step`` is a :class:`_Counted`
    ``(x, state, data) -> (x_next, state_next, loss at x, sum of squares at x, first-order
    measure at x)``; it stops when :func:`_stalled` and the measure is at most :data:`GTOL`."""
    _check_steps(steps)
    jstep = step.jitted
    traces0 = step.traces
    x, state = x0, state0
    losses: list[float] = []
    scales: list[float] = []
    iterates: list = []
    best = 0
    status, reason = "budget", f"the step cap ({steps}) was reached"
    over = 0
    wait = diverge_patience(steps)
    t0 = time.perf_counter()
    compile_s = 0.0
    with _progress(steps, desc) as bar:
        for k in range(steps + 1):
            x_new, state_new, loss, scale, measure = jstep(x, state, data)
            loss, scale, measure = float(loss), float(scale), float(measure)
            if k == 0:
                compile_s = time.perf_counter() - t0
            if not np.isfinite(loss):
                status, reason = "diverged", f"non-finite loss at step {k}"
                break
            losses.append(loss)
            scales.append(scale)
            iterates.append(x)
            if loss < losses[best]:
                best = len(losses) - 1
            over = over + 1 if loss - losses[best] > (DIVERGE_FACTOR - 1.0) * _floor(scales, best) else 0
            if over >= wait:
                status, reason = "diverged", (f"loss {loss:.3g} stayed far above the best "
                                              f"{losses[best]:.3g} for {over} steps")
                break
            if k == steps:
                break
            if _stalled(scales, tol, patience) and measure <= GTOL:
                status, reason = "converged", (f"relative decrease <= {tol:g} over {patience} steps, "
                                               f"first-order measure {measure:.2g}")
                break
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.3e}")
            x, state = x_new, state_new
    if status == "budget" and losses and losses[-1] - losses[best] > (DIVERGE_FACTOR - 1.0) * _floor(scales, best):
        status, reason = "diverged", (f"final loss {losses[-1]:.3g} is far above the best "
                                      f"{losses[best]:.3g}")
    if not losses:
        iterates, losses = [x0], [float("nan")]
    return FitResult(unravel(iterates[best]), np.asarray(losses), len(losses) - 1, status == "converged",
                     time.perf_counter() - t0, compile_s, step.traces - traces0, name, status=status,
                     best_step=best, reason=reason, coords=coords)


# ---- Adam ----------------------------------------------------------------------------------


@lru_cache(maxsize=128)
def _adam(objective, scale_fn, lr: float):
    """(optimizer, counted step) of Adam for one objective (cached: one compile)."""
    sched = optax.linear_schedule(0.0, lr, ADAM_WARMUP)
    opt = optax.chain(optax.adam(sched),
                      optax.contrib.reduce_on_plateau(factor=0.5, patience=10, rtol=1e-4,
                                                      cooldown=5, min_scale=ADAM_MIN_SCALE))

    def step(u, state, data):
        loss, g = jax.value_and_grad(objective)(u, data)
        # a non-finite gradient (never expected) must not poison the parameters
        g = jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), g)
        upd, state = opt.update(g, state, u, value=loss)
        scale = optax.tree_utils.tree_get(state, "scale")
        # the plateau scale at its floor means no further progress at any rate: Adam's measure
        measure = jnp.where(scale <= ADAM_MIN_SCALE * 1.0001, 0.0, 1.0)
        return optax.apply_updates(u, upd), state, loss, scale_fn(u, data), measure

    return opt, _Counted(step)


def adam(objective, u0, data, *, steps: int = 300, lr: float = 0.05, tol: float = 1e-5,
         patience: int = 20, desc: str = "fit", scale_fn=None) -> FitResult:
    """Adam with a fixed warm-up and a learning rate halved on plateaus (see the module)."""
    _check_steps(steps)
    opt, step = _adam(objective, scale_fn or _abs_of(objective), float(lr))
    return _loop(step, u0, opt.init(u0), data, steps=steps, tol=tol, patience=patience,
                 desc=desc, name="adam", coords="u")


@lru_cache(maxsize=256)
def _abs_of(objective):
    """The scale of relative tests when the objective has no separate sum of squares."""
    return lambda x, data: jnp.abs(objective(x, data))


# ---- L-BFGS / L-BFGS-B (jaxopt) --------------------------------------------------------------


def _grad_measure(g, x, loss_scale, lo=None, hi=None):
    """max |projected gradient| · (|x| + 1) / S: the relative first-order change left (the
    projection zeroes components on a bound that push outward)."""
    gf, _ = jax.flatten_util.ravel_pytree(g)
    xf, _ = jax.flatten_util.ravel_pytree(x)
    if lo is not None:
        lf, _ = jax.flatten_util.ravel_pytree(lo)
        hf, _ = jax.flatten_util.ravel_pytree(hi)
        gf = jnp.where(((xf <= lf) & (gf > 0)) | ((xf >= hf) & (gf < 0)), 0.0, gf)
    return jnp.max(jnp.abs(gf) * (jnp.abs(xf) + 1.0)) / jnp.maximum(loss_scale, 1e-30)


@lru_cache(maxsize=128)
def _lbfgs(objective, scale_fn, steps: int):
    import jaxopt

    solver = jaxopt.LBFGS(fun=objective, maxiter=steps, tol=0.0, maxls=20)

    def step(x, state, data):
        s = scale_fn(x, data)
        measure = _grad_measure(state.grad, x, s)
        x_new, state_new = solver.update(x, state, data)
        return x_new, _strong(state_new), state.value, s, measure

    return solver, _Counted(step)


def lbfgs(objective, u0, data, *, steps: int = 200, tol: float = 1e-6, patience: int = 5,
          desc: str = "fit", scale_fn=None) -> FitResult:
    """jaxopt L-BFGS (zoom line search) over unconstrained values, one iteration at a time."""
    _check_steps(steps)
    solver, step = _lbfgs(objective, scale_fn or _abs_of(objective), int(steps))
    return _loop(step, u0, _solver_state(solver, step, u0, data), data, steps=steps, tol=tol,
                 patience=patience, desc=desc, name="lbfgs", coords="u")


@lru_cache(maxsize=128)
def _lbfgsb(objective, scale_fn, steps: int):
    import jaxopt

    solver = jaxopt.LBFGSB(fun=objective, maxiter=steps, tol=0.0, maxls=20)

    def step(x, state, data):
        inner, (lo, hi) = data
        s = scale_fn(x, inner)
        measure = _grad_measure(state.grad, x, s, lo, hi)
        x_new, state_new = solver.update(x, state, (lo, hi), inner)
        return x_new, _strong(state_new), state.value, s, measure

    return solver, _Counted(step)


def lbfgsb(objective, z0, data, bounds, *, steps: int = 200, tol: float = 1e-6, patience: int = 5,
           desc: str = "fit", scale_fn=None) -> FitResult:
    """jaxopt L-BFGS-B in box coordinates ``z`` within ``bounds`` = (lo, hi) pytrees."""
    _check_steps(steps)
    solver, step = _lbfgsb(objective, scale_fn or _abs_of(objective), int(steps))
    lo, hi = bounds
    z0 = jax.tree.map(lambda z, a, b: jnp.clip(z, a, b), z0, lo, hi)
    both = (data, (lo, hi))
    state = _strong(jax.jit(solver.init_state)(z0, (lo, hi), data))
    out = jax.eval_shape(step.fn, z0, state, both)[1]
    state = jax.tree.map(lambda a, s: jnp.asarray(a, s.dtype), state, out)
    return _loop(step, z0, state, both, steps=steps, tol=tol, patience=patience, desc=desc,
                 name="lbfgsb", coords="box")


def _solver_state(solver, step, x0, data):
    # jitted: run op by op, init_state (the objective and its gradient at x0) compiles every
    # primitive separately, seconds per fit
    state = _strong(jax.jit(solver.init_state)(x0, data))
    # the initial state must carry the dtypes the update returns, else the second step retraces
    out = jax.eval_shape(step.fn, x0, state, data)[1]
    return jax.tree.map(lambda a, s: jnp.asarray(a, s.dtype), state, out)


# ---- Levenberg–Marquardt ---------------------------------------------------------------------


def leaf_jacobian(fn, tree, data):
    """∂fn(tree, data)/∂tree as [N, n] (n = the coordinates of ``tree`` in ``ravel_pytree``'s
    order): forward mode one leaf at a time, the other leaves held fixed, so a column carries
    tangents only through what its leaf reaches. A colour or ramp leaf applied after a blur costs
    an element-wise product per column instead of a blur (the blur's primal is shared: one
    jitted graph, and XLA merges the identical primal computations of the leaves' passes).
    Measured on ``combined`` (33 coordinates): see BENCHMARKS.md."""
    leaves, treedef = jax.tree.flatten(tree)
    cols = []
    for i, leaf in enumerate(leaves):
        def one(x, i=i):
            parts = list(leaves)
            parts[i] = x
            return fn(jax.tree.unflatten(treedef, parts), data)
        j = jax.jacfwd(one)(leaf)
        cols.append(j.reshape(j.shape[0], -1))
    return jnp.concatenate(cols, axis=1)


@lru_cache(maxsize=128)
def _lm_kernels(residual_fn, unravel):
    """(linearise, value) jitted once per residual function: the normal equations J^T J, J^T r
    and the sum of squares at z; the sum of squares alone."""
    def res(z, data):
        return residual_fn(unravel(z), data)

    def linearise(z, data):
        r = res(z, data)
        jac = leaf_jacobian(residual_fn, unravel(z), data)
        return jac.T @ jac, jac.T @ r, jnp.sum(r * r)

    def value(z, data):
        r = res(z, data)
        return jnp.sum(r * r)

    return _Counted(linearise), _Counted(value)


def levenberg_marquardt(residual_fn, z0, data, *, bounds=None, offset: float = 0.0,
                        steps: int = 50, tol: float = 1e-6, patience: int = 2,
                        desc: str = "fit") -> FitResult:
    """Projected Levenberg–Marquardt on ``residual_fn(z, data)`` (a vector) within ``bounds``
    (lo, hi pytrees like ``z0``; None: unbounded); the Jacobian by forward mode at every accepted
    iterate (:func:`lm_loop` says how it steps and stops). The loss is Σ r² − ``offset``."""
    _check_steps(steps)
    flat0, unravel = jax.flatten_util.ravel_pytree(z0)
    lin, val = _lm_kernels(residual_fn, unravel)

    def linearise(z):
        h, g, s = lin.jitted(jnp.asarray(z, jnp.float32), data)
        return np.asarray(h, np.float64), np.asarray(g, np.float64), float(s)

    def value(z):
        return float(val.jitted(jnp.asarray(z, jnp.float32), data))

    lin0, val0 = lin.traces, val.traces
    out = lm_loop(linearise, value, z0, bounds=bounds, offset=offset, steps=steps, tol=tol,
                  patience=patience, desc=desc)
    # traces per kernel (linearise, value): 1 on a first fit, 0 once compiled, more = a retrace
    out.compiles = max(lin.traces - lin0, val.traces - val0)
    return out


def _flat_bounds(bounds, n: int):
    if bounds is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    return (np.asarray(jax.flatten_util.ravel_pytree(bounds[0])[0], np.float64),
            np.asarray(jax.flatten_util.ravel_pytree(bounds[1])[0], np.float64))


def _box_step(a, g, z, lo, hi, free, rounds: int = 8):
    """The step δ minimising gᵀδ + ½ δᵀAδ with z + δ inside [lo, hi], by bound fixing: solve on
    the free coordinates, fix those the solution carries past a bound at that bound, solve the
    rest again (at most ``rounds`` times; the last solution is projected)."""
    free = free.copy()
    step = np.zeros_like(z)
    for _ in range(rounds):
        fixed = ~free
        rhs = g[free] + a[np.ix_(free, fixed)] @ step[fixed]
        step[free] = -np.linalg.solve(a[np.ix_(free, free)], rhs)
        t = z + step
        out = free & ((t < lo) | (t > hi))
        if not out.any():
            break
        step[out] = np.clip(t[out], lo[out], hi[out]) - z[out]
        free &= ~out
        if not free.any():
            break
    return step


def _blocks(h: np.ndarray) -> list[np.ndarray] | None:
    """The coordinates of each independent block of ``h`` (connected components of its non-zero
    pattern), or None when it is one block. A model whose colour channels never meet (a table per
    channel: ``lut``'s 384 coordinates are three blocks of 128) then solves three small systems,
    9× less work than one large one, with the same solution (the other entries are exact zeros)."""
    n = h.shape[0]
    if n < 8:
        return None
    rows, cols = np.nonzero(h)
    parent = np.arange(n)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in zip(rows[rows < cols].tolist(), cols[rows < cols].tolist(), strict=True):
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    labels = np.fromiter((root(i) for i in range(n)), int, n)
    uniq = np.unique(labels)
    if uniq.size == 1:
        return None
    return [np.flatnonzero(labels == u) for u in uniq]


def _same_blocks(h: np.ndarray, blocks: list[np.ndarray] | None) -> bool:
    """Whether ``h`` has no non-zero entry between two of ``blocks``."""
    if blocks is None:
        return True
    label = np.empty(h.shape[0], int)
    for k, b in enumerate(blocks):
        label[b] = k
    return not np.any(h[label[:, None] != label[None, :]])


def _block_step(a, g, z, lo, hi, free, blocks) -> np.ndarray:
    """:func:`_box_step` on each independent block of ``a`` (see :func:`_blocks`)."""
    if blocks is None:
        return _box_step(a, g, z, lo, hi, free)
    step = np.zeros_like(z)
    for b in blocks:
        if free[b].any():
            step[b] = _box_step(a[np.ix_(b, b)], g[b], z[b], lo[b], hi[b], free[b])
    return step


def lm_loop(linearise, value, z0, *, bounds=None, offset: float = 0.0, steps: int = 50,
            tol: float = 1e-6, patience: int = 2, desc: str = "fit", name: str = "lm") -> FitResult:
    """The projected Levenberg–Marquardt loop over flat coordinates.

    ``linearise(z) -> (H = JᵀJ, g = Jᵀr, S = Σ r²)`` and ``value(z) -> S`` (float64 NumPy on
    the flat coordinates of the pytree ``z0``). Per iteration: coordinates on a bound whose
    gradient pushes outward are held (active set); (H + λ·diag H) δ = −g on the others (Marquardt's
    scaling: invariant to each coordinate's units), z + δ projected into the bounds; accepted when S
    falls (λ scaled by max(1/3, 1 − (2ρ − 1)³), ρ the gain ratio), else λ·ν with ν doubling
    (Nielsen 1999). **Converged** when ``patience`` accepted steps in a row each lowered S by at
    most ``tol``·S and the first-order measure — the decrease a diagonally scaled step on the free
    coordinates predicts, ½ Σ g²/H_ii — is at most ``tol``·S, or when no damping up to 1e10
    lowers S (a stationary point); ``budget`` after ``steps`` iterations.
    """
    _check_steps(steps)
    flat0, unravel = jax.flatten_util.ravel_pytree(z0)
    n = int(flat0.size)
    lo, hi = _flat_bounds(bounds, n)
    coords = "box" if bounds is not None else "u"
    t0 = time.perf_counter()
    z = np.clip(np.asarray(flat0, np.float64), lo, hi)
    h, g, s = linearise(z)
    compile_s = time.perf_counter() - t0
    if not np.isfinite(s) or not np.all(np.isfinite(h)) or not np.all(np.isfinite(g)):
        return FitResult(unravel(jnp.asarray(z, jnp.float32)), np.asarray([np.nan]), 0, False,
                         time.perf_counter() - t0, compile_s, 0, name, status="diverged",
                         reason="non-finite loss or Jacobian at the start", coords=coords)
    losses, best_z = [s - offset], z.copy()
    diag0 = float(np.maximum(np.diag(h), 0.0).max()) if n else 0.0
    blocks = _blocks(h)
    lam, nu = 1e-3, 2.0
    small = 0  # consecutive accepted steps with a relative decrease <= tol
    jacobians, rejected = 1, 0
    status, reason = "budget", f"the iteration cap ({steps}) was reached"
    with _progress(steps, desc) as bar:
        for _ in range(steps):
            free = ~(((z <= lo) & (g > 0)) | ((z >= hi) & (g < 0)))
            d = np.maximum(np.diag(h), 1e-9 * max(diag0, 1e-30))
            decrement = 0.5 * float(np.sum(g[free] ** 2 / d[free]))
            try:
                step = _block_step(h + lam * np.diag(d), g, z, lo, hi, free, blocks)
            except np.linalg.LinAlgError:
                lam, nu = lam * nu, nu * 2.0
                continue
            z_t = np.clip(z + step, lo, hi)
            dz = z_t - z
            pred = -(g @ dz + 0.5 * dz @ h @ dz)
            s_t = value(z_t)
            bar.update(1)
            if np.isfinite(s_t) and s_t < s:
                # a decrease is taken even where the model predicted none (a projected step)
                rho = (s - s_t) / pred if pred > 0 else 0.0
                rel = (s - s_t) / max(s, 1e-30)
                z = z_t
                h, g, s = linearise(z)
                if not _same_blocks(h, blocks):
                    blocks = _blocks(h)
                jacobians += 1
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                losses.append(s - offset)
                best_z = z.copy()
                bar.set_postfix(loss=f"{s - offset:.3e}")
                small = small + 1 if rel <= tol else 0
                if small >= patience and decrement <= tol * max(s, 1e-30):
                    status, reason = "converged", (f"relative decrease <= {tol:g} for {patience} "
                                                   f"steps, first-order measure "
                                                   f"{decrement / max(s, 1e-30):.2g}")
                    break
            else:
                rejected += 1
                losses.append(s - offset)
                lam, nu = lam * nu, nu * 2.0
                if lam > 1e10:
                    status, reason = "converged", ("no damping lowers the loss: a stationary point "
                                                   f"(first-order measure {decrement / max(s, 1e-30):.2g})")
                    break
    arr = np.asarray(losses)
    return FitResult(unravel(jnp.asarray(best_z, jnp.float32)), arr, len(arr) - 1, status == "converged",
                     time.perf_counter() - t0, compile_s, 0, name, status=status,
                     best_step=int(np.argmin(arr)), reason=reason, coords=coords,
                     extra={"jacobians": jacobians, "rejected": rejected, "damping": lam, "params": n})


# ---- dispatch -------------------------------------------------------------------------------


def resolve_optimizer(name: str, n_params: int, linear: bool = False) -> str:
    """``auto`` → ``lm`` for a model linear in its coordinates (one image Jacobian:
    :mod:`difftrans.fit.linear`) or of at most :data:`LM_MAX_PARAMS` coordinates, else ``lbfgsb``."""
    if name not in OPTIMIZERS:
        raise FieldError("optimizer", f"use one of {', '.join(OPTIMIZERS)}, got {name!r}.")
    if name != "auto":
        return name
    return "lm" if linear or n_params <= LM_MAX_PARAMS else "lbfgsb"


def run_optimizer(name: str, objective, residual_fn, x0, data, *, steps: int, lr: float = 0.05,
                  tol: float = 1e-5, desc: str = "fit", bounds=None, offset: float = 0.0,
                  scale_fn=None) -> FitResult:
    """Dispatch by name. ``x0`` in the optimiser's coordinates (:data:`COORDS`); ``bounds`` the
    box bounds (``lm``, ``lbfgsb``); ``offset`` the constant the loss subtracts from the sum of
    squares (``lm``); ``scale_fn(x, data)`` the sum of squares of the relative tests."""
    if name == "auto":
        name = resolve_optimizer(name, int(jax.flatten_util.ravel_pytree(x0)[0].size))
    if name == "adam":
        return adam(objective, x0, data, steps=steps, lr=lr, tol=tol, desc=desc, scale_fn=scale_fn)
    if name == "lbfgs":
        return lbfgs(objective, x0, data, steps=steps, tol=tol, desc=desc, scale_fn=scale_fn)
    if name == "lbfgsb":
        if bounds is None:
            raise FieldError("bounds", "lbfgsb needs the box bounds of the coordinates.")
        return lbfgsb(objective, x0, data, bounds, steps=steps, tol=tol, desc=desc, scale_fn=scale_fn)
    if name == "lm":
        if residual_fn is None:
            raise FieldError("optimizer", "lm needs the residual function of the objective.")
        return levenberg_marquardt(residual_fn, x0, data, bounds=bounds, offset=offset, steps=steps,
                                   tol=tol, desc=desc)
    raise FieldError("optimizer", f"use one of {', '.join(OPTIMIZERS)}, got {name!r}.")
