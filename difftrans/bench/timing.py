"""JAX-side timings: forward render, value-and-gradient of the fitting loss, and whole fits.

Every timing is the **median of repeated runs after a warm-up**, wall clock, with the work
finished (``block_until_ready``). Compilation is measured separately: ``compile_ms`` is the time
of ``jit(...).lower(...).compile()`` (tracing, lowering and XLA compilation), and the timed runs
call the compiled executable, so they never include it.

Units: ms (``*_ms``), s (``*_seconds``), ns per pixel per light (``ns_per_pixel_light``).
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["bench_scene", "bench_inputs", "compile_timed", "median_ms", "forward_point",
           "value_and_grad_point", "fit_point", "loglog_slope"]


def bench_scene(res: int, n_lights: int, scene_name: str = "skin_sphere"):
    """The scene at ``res``² with ``n_lights`` lights: the scene's own lights first (the skin
    sphere's ring of 8), then, beyond those, the ring again rotated by half a step about its
    axis (the y axis through the object's centre), then by a quarter step, and so on."""
    from ..scene import load_scene

    sc = load_scene(scene_name, resolution=(res, res))
    lights = list(sc.lights)
    base = list(sc.lights)
    centre = np.asarray(sc.mesh.bounding_sphere[0], float)
    k = 1
    while len(lights) < n_lights:
        angle = math.pi / len(base) / k  # half a ring step, then a quarter, ...
        c, s = math.cos(angle), math.sin(angle)
        for lt in base:
            if len(lights) >= n_lights:
                break
            v = np.asarray(lt.position, float) - centre
            rot = np.array([c * v[0] + s * v[2], v[1], -s * v[0] + c * v[2]]) + centre
            lights.append(replace(lt, name=f"{lt.name}_extra{k}", position=tuple(float(x) for x in rot)))
        k += 1
    lights = lights[:n_lights]
    names = {lt.name for lt in lights}
    return sc.with_lights(lights, heldout=[h for h in sc.heldout if h in names])


def bench_inputs(model, res: int, n_lights: int, passes_opts, scene_name: str = "skin_sphere"):
    """(scene, SceneInputs) with the model's passes (and the depth map its shader reads)."""
    from ..export.gl import shader_passes
    from ..passes import build_inputs

    sc = bench_scene(res, n_lights, scene_name)
    return sc, build_inputs(sc, shader_passes(model), passes_opts)


def compile_timed(fn, *args):
    """(compiled executable, compile ms): ``jax.jit(fn).lower(*args).compile()``, timed."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, (time.perf_counter() - t0) * 1e3


def median_ms(fn, *args, repeats: int = 5, warmup: int = 1) -> dict:
    """{"ms": median, "min_ms", "max_ms", "repeats"} of ``fn(*args)`` (blocked) after warm-up."""
    for _ in range(warmup):
        jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append((time.perf_counter() - t0) * 1e3)
    return {"ms": float(np.median(times)), "min_ms": float(np.min(times)),
            "max_ms": float(np.max(times)), "repeats": int(repeats)}


def forward_point(model, params, inputs, repeats: int, *, return_compiled: bool = False):
    """One forward timing of ``model.render_lights`` on every light of ``inputs`` (ms per frame
    of all lights), with the per-light and per-pixel-per-light costs; with ``return_compiled``,
    ``(timing, (compiled executable, compile ms))``."""
    compiled, compile_ms = compile_timed(model.render_lights, params, inputs.buffers, inputs.lights)
    t = median_ms(compiled, params, inputs.buffers, inputs.lights, repeats=repeats)
    h, w = (int(x) for x in np.asarray(inputs.buffers.screen.mask).shape)
    n_l = int(np.asarray(inputs.lights.light.kind).shape[0])
    k = int(inputs.buffers.screen.supersample)
    point = t | {"res": w // k, "pixels": (h // k) * (w // k), "lights": n_l, "compile_ms": compile_ms,
                 "ms_per_light": t["ms"] / n_l,
                 "ns_per_pixel_light": t["ms"] * 1e6 / ((h // k) * (w // k) * n_l)}
    return (point, (compiled, compile_ms)) if return_compiled else point


def _loss_data(model, params, inputs, loss: str):
    """(objective, u0, data): the fitting objective of :func:`difftrans.fit.solve.objectives`
    (unconstrained coordinates) with targets = the model's own images at 1.2× its parameters'
    render, encoded as the fit encodes them (the cost of the loss does not depend on the target
    values)."""
    from ..fit.losses import encoded_targets, exposure_of
    from ..fit.solve import FitBatch, objectives
    from ..render.buffers import resolve
    from ..render.constraints import to_unconstrained

    objective, _ = objectives(model, loss)
    s = inputs.buffers.screen
    weight = resolve(s.mask[..., None], s.supersample)[..., 0]
    targets = 1.2 * jax.jit(model.render_lights)(params, inputs.buffers, inputs.lights)
    n = targets.shape[0]
    weights = jnp.broadcast_to(weight, (n,) + weight.shape)
    k = exposure_of(np.asarray(targets), np.asarray(weight))
    # per light for ``lab``, one scalar for the other losses (as the fitter's batch)
    exposure = jnp.full((n,), k, jnp.float32) if loss == "lab" else jnp.float32(k)
    encoded, offset = encoded_targets(targets, loss, exposure, None, weights)
    data = FitBatch(inputs.buffers, inputs.lights, encoded, weights, exposure, jnp.ones_like(weight),
                    jnp.asarray(offset, jnp.float32))
    return objective, to_unconstrained(model.constraints, params), data


def value_and_grad_point(model, params, inputs, repeats: int, loss: str = "log",
                         forward=None) -> dict:
    """Value-and-gradient of the image loss (the fitting step's work, without the optimiser's
    update) against the forward render, timed back to back on the same inputs; ``ratio`` =
    value-and-gradient ms / forward ms. ``forward``: (compiled render_lights, compile ms) for
    these inputs when already compiled."""
    objective, u0, data = _loss_data(model, params, inputs, loss)
    vg, vg_compile = compile_timed(jax.value_and_grad(objective), u0, data)
    if forward is None:
        forward = compile_timed(model.render_lights, params, inputs.buffers, inputs.lights)
    fwd, fwd_compile = forward
    # alternate the two so that a change of machine load affects both alike
    a, b = [], []
    for _ in range(max(1, repeats)):
        a.append(median_ms(fwd, params, inputs.buffers, inputs.lights, repeats=1)["ms"])
        b.append(median_ms(vg, u0, data, repeats=1)["ms"])
    f_ms, v_ms = float(np.median(a)), float(np.median(b))
    n_l = int(np.asarray(inputs.lights.light.kind).shape[0])
    res = int(np.asarray(inputs.buffers.screen.mask).shape[1]) // int(inputs.buffers.screen.supersample)
    return {"res": res, "lights": n_l, "loss": loss, "ms": v_ms, "forward_ms": f_ms,
            "ratio": v_ms / f_ms, "compile_ms": vg_compile, "forward_compile_ms": fwd_compile,
            "repeats": int(repeats)}


def fit_point(model, data, cfg) -> dict:
    """One fit with :func:`~difftrans.fit.fitting.fit_model` (ground truth already in ``data``):
    the optimiser loop's seconds with and without its first (compiling) step, steps taken,
    convergence, the final loss and the held-out ΔE00 (a check that the fit is a real one)."""
    from ..fit.fitting import fit_model

    t0 = time.perf_counter()
    fit = fit_model(model, data, cfg, desc=f"bench {model.name} {cfg.optimizer}")
    total = time.perf_counter() - t0
    r = fit.result
    steady = max(r.seconds - r.compile_seconds, 0.0)
    return {"optimizer": cfg.optimizer, "seconds": float(r.seconds),
            "compile_seconds": float(r.compile_seconds), "steady_seconds": float(steady),
            "steps": int(r.steps), "converged": bool(r.converged),
            "ms_per_step": float(steady / max(r.steps - 1, 1) * 1e3) if r.steps > 1 else float(r.seconds * 1e3),
            "compiles": int(r.compiles), "initial_loss": float(r.losses[0]),
            "final_loss": float(r.losses[-1]),
            "heldout_delta_e00": float(fit.heldout_mean["delta_e00_mean"]),
            "fit_model_seconds": float(total), "step_budget": int(cfg.steps), "lights": len(data.train),
            "res": int(data.scene.resolution[0])}


def loglog_slope(xs, ys) -> float | None:
    """Least-squares slope of log(y) against log(x) (1 = linear growth); None with < 2 points."""
    xs, ys = np.asarray(xs, float), np.asarray(ys, float)
    ok = (xs > 0) & (ys > 0) & np.isfinite(ys)
    if ok.sum() < 2 or np.ptp(np.log(xs[ok])) == 0:
        return None
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0])
