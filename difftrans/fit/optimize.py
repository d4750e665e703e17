"""Optimisers over unconstrained parameters: optax Adam (default), jaxopt L-BFGS and
Levenberg–Marquardt.

Each runner takes a pure objective of the unconstrained parameter pytree ``u`` and the fixed
``data`` pytree (buffers, lights, targets: passed as arguments, never baked into the compiled
function as constants), jits one step once, and loops in Python so it can stop on convergence and
record the loss curve. The jitted step is compiled once: the number of traces is recorded in
``FitResult.compiles`` (1 means no recompilation between iterations).

Convergence: stop when the relative loss change over the last ``patience`` steps falls below
``tol``, or at the step budget.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import optax

__all__ = ["FitResult", "OPTIMIZERS", "adam", "lbfgs", "levenberg_marquardt", "run_optimizer"]

OPTIMIZERS = ("adam", "lbfgs", "lm")


@dataclass
class FitResult:
    """Outcome of one optimisation.

    Attributes:
        u: final unconstrained parameters (pytree).
        losses: [steps + 1] objective values, the initial one first.
        steps: iterations taken.
        converged: whether the tolerance stopped it (False: step budget).
        seconds: wall time of the loop (compilation included; see ``compile_seconds``).
        compile_seconds: time of the first (compiling) step.
        compiles: number of times the step was traced.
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


def _check_steps(steps):
    if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
        raise ValueError(f"steps: the step budget must be a whole number >= 1, got {steps!r}.")


def _converged(losses: list[float], tol: float, patience: int) -> bool:
    if len(losses) <= patience:
        return False
    old, new = losses[-1 - patience], losses[-1]
    return abs(old - new) <= tol * max(abs(old), 1e-30)


def _strong(tree):
    """Drop JAX's weak types (Python-scalar origin) so the jitted update sees the same input
    types on its first and later calls (jaxopt's initial states contain weak-typed scalars)."""
    def strong(x):
        if isinstance(x, bool):
            return x
        if isinstance(x, int | float):  # e.g. LevenbergMarquardt's increase_factor = 2
            return jnp.asarray(x, jnp.float32)
        return x.astype(x.dtype) if hasattr(x, "astype") else x

    return jax.tree.map(strong, tree)


def _progress(total, desc):
    from tqdm.auto import tqdm
    return tqdm(total=total, desc=desc, disable=None, leave=False, unit="step")


def adam(objective, u0, data, *, steps: int = 300, lr: float = 0.05, tol: float = 1e-5,
         patience: int = 20, desc: str = "fit") -> FitResult:
    """Adam with a cosine-decayed learning rate (warm-up 5 % of the budget)."""
    _check_steps(steps)
    sched = optax.warmup_cosine_decay_schedule(0.0, lr, max(1, steps // 20), steps, lr * 0.02)
    opt = optax.adam(sched)
    traces = [0]

    def step(u, state, data):
        traces[0] += 1
        loss, g = jax.value_and_grad(objective)(u, data)
        # a non-finite gradient (never expected) must not poison the parameters
        g = jax.tree.map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), g)
        upd, state = opt.update(g, state, u)
        return optax.apply_updates(u, upd), state, loss

    step = jax.jit(step)
    u, state = u0, opt.init(u0)
    losses: list[float] = []
    t0 = time.perf_counter()
    compile_s = 0.0
    converged = False
    with _progress(steps, desc) as bar:
        for k in range(steps):
            u_new, state, loss = step(u, state, data)
            loss = float(loss)
            if k == 0:
                compile_s = time.perf_counter() - t0
            if not np.isfinite(loss):
                break
            losses.append(loss)
            u = u_new
            bar.update(1)
            bar.set_postfix(loss=f"{loss:.3e}")
            if _converged(losses, tol, patience):
                converged = True
                break
    # the loss at the final parameters, from the same compiled step (its update is discarded)
    losses.append(float(step(u, state, data)[2]))
    return FitResult(u, np.asarray(losses), len(losses) - 1, converged, time.perf_counter() - t0,
                     compile_s, traces[0], "adam")


def _solver_loop(solver, x0, data, value_of, *, steps: int, tol: float, patience: int, desc: str,
                 name: str, unravel=lambda x: x) -> FitResult:
    """Step a jaxopt solver one jitted ``update`` at a time, recording ``value_of(x, state)``
    (the objective at the new iterate) and stopping on convergence."""
    traces = [0]

    def step(x, state, data):
        x, state = solver.update(x, state, data)
        return x, _strong(state)

    def update(x, state, data):
        traces[0] += 1
        return step(x, state, data)

    # jitted: run op by op, init_state (the objective and its gradient at x0) compiles every
    # primitive separately, seconds per fit
    state = _strong(jax.jit(solver.init_state)(x0, data))
    # the initial state must carry the dtypes the update returns (jaxopt's LM starts
    # increase_factor as an int and returns a float), else the second step retraces
    out = jax.eval_shape(step, x0, state, data)[1]
    state = jax.tree.map(lambda a, s: jnp.asarray(a, s.dtype), state, out)
    update = jax.jit(update)
    x = x0
    losses = [value_of(x0, None)]
    t0 = time.perf_counter()
    compile_s = 0.0
    converged = False
    with _progress(steps, desc) as bar:
        for k in range(steps):
            x_new, state_new = update(x, state, data)
            val = value_of(x_new, state_new)
            if k == 0:
                compile_s = time.perf_counter() - t0
            if not np.isfinite(val):
                break
            x, state = x_new, state_new
            losses.append(val)
            bar.update(1)
            bar.set_postfix(loss=f"{val:.3e}")
            if _converged(losses, tol, patience):
                converged = True
                break
    return FitResult(unravel(x), np.asarray(losses), len(losses) - 1, converged,
                     time.perf_counter() - t0, compile_s, traces[0], name)


def lbfgs(objective, u0, data, *, steps: int = 200, tol: float = 1e-6, patience: int = 5,
          desc: str = "fit") -> FitResult:
    """jaxopt L-BFGS (zoom line search), stepped one iteration at a time."""
    import jaxopt

    _check_steps(steps)
    solver = jaxopt.LBFGS(fun=objective, maxiter=steps, tol=0.0, maxls=20)
    obj = jax.jit(objective)

    def value_of(u, state):
        return float(obj(u, data)) if state is None else float(state.value)

    return _solver_loop(solver, u0, data, value_of, steps=steps, tol=tol, patience=patience,
                        desc=desc, name="lbfgs")


def levenberg_marquardt(residual_fn, u0, data, *, objective=None, steps: int = 50,
                        tol: float = 1e-6, patience: int = 10, desc: str = "fit") -> FitResult:
    """jaxopt Levenberg–Marquardt on the least-squares form (residual vector of ``u``).

    The loss curve records ``objective`` (the same loss the other optimisers report) when given,
    else the mean squared residual.
    """
    import jaxopt

    _check_steps(steps)
    flat0, unravel = jax.flatten_util.ravel_pytree(u0)

    def res_flat(x, data):
        return residual_fn(unravel(x), data)

    n_res = jax.eval_shape(res_flat, flat0, data).shape[0]
    if objective is None:
        def objective(u, data):
            return jnp.sum(residual_fn(u, data) ** 2) / n_res
    obj = jax.jit(lambda x, data: objective(unravel(x), data))
    # materialised forward-mode Jacobian (few parameters, many residuals) and a Cholesky solve
    # of the normal equations; jaxopt builds the jacfwd itself (passing jac_fun together with
    # materialize_jac=True leaves it unset in jaxopt 0.8.5)
    solver = jaxopt.LevenbergMarquardt(residual_fun=res_flat, maxiter=steps, tol=0.0, xtol=0.0,
                                       gtol=0.0, materialize_jac=True, solver="cholesky")
    return _solver_loop(solver, flat0, data, lambda x, state: float(obj(x, data)), steps=steps,
                        tol=tol, patience=patience, desc=desc, name="lm", unravel=unravel)


def run_optimizer(name: str, objective, residual_fn, u0, data, *, steps: int, lr: float = 0.05,
                  tol: float = 1e-5, desc: str = "fit") -> FitResult:
    """Dispatch by name (``adam``, ``lbfgs``, ``lm``)."""
    if name == "adam":
        return adam(objective, u0, data, steps=steps, lr=lr, tol=tol, desc=desc)
    if name == "lbfgs":
        return lbfgs(objective, u0, data, steps=steps, tol=tol * 0.1, desc=desc)
    if name == "lm":
        return levenberg_marquardt(residual_fn, u0, data, objective=objective, steps=steps,
                                   tol=tol * 0.1, desc=desc)
    raise ValueError(f"optimizer: use one of {', '.join(OPTIMIZERS)}, got {name!r}.")
