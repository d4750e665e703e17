"""``difftrans bench``: how fast every model is, beside its like-for-like peers on the same CPU.

For every model on the default scene (``skin_sphere``, the model's physical initial guess):

* **forward**: ``render_lights`` per frame at each resolution (1 light) and with each number of
  lights batched at one resolution, with per-light and per-pixel costs and the log-log slopes of
  time against pixels and lights (1.0 = linear);
* **value_and_grad**: ``jax.value_and_grad`` of the fitting loss (the work of one optimiser
  step) and its ratio to the forward render on the same inputs;
* **fit**: whole fits to Mitsuba ground truth with Adam and L-BFGS through
  :func:`~difftrans.fit.fitting.prepare_data` / :func:`~difftrans.fit.fitting.fit_model`, the
  optimiser's seconds (compile step separately) and steps apart from ground-truth rendering;
* **glsl**: the model's exported GLSL rendered by Mesa llvmpipe (or whatever GL driver EGL finds)
  on the same G-buffer, light maps and lights (:mod:`difftrans.bench.glsl`);
* **memory**: peak resident memory of a fit, in a subprocess;

and Mitsuba's ground truth of the same image at the study's spp (training and scoring), so each
trick's speed-up over path tracing is a ratio of two numbers from one run.

:func:`run_bench` returns the result (a JSON-able dict, format ``difftrans-bench`` v1) and writes
it; :func:`~difftrans.bench.report.write_markdown` turns that JSON into BENCHMARKS.md and its
chart, so a rerun on a quiet machine regenerates the document from fresh numbers.

Units everywhere: ms (``*_ms``), seconds (``*_seconds``), MiB (``*_mib``), ns per pixel per light.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import FieldError
from ..render.registry import MODEL_NAMES

__all__ = ["BenchConfig", "run_bench", "amend_bench", "BENCH_FORMAT", "BENCH_VERSION", "TARGETS"]

BENCH_FORMAT = "difftrans-bench"
BENCH_VERSION = 1

#: the issue's targets: forward ≤ its GLSL on llvmpipe (at ``target_res``), value-and-gradient
#: ≤ 4 × forward, a full fit of wrap or tsd (8 lights at 256²) under 30 s
TARGETS = {"forward_vs_glsl": 1.0, "value_and_grad_ratio": 4.0, "fit_seconds": 30.0}
#: the models the ``fit_seconds`` target is set for (the project's speed goal: a full fit of a
#: cheap trick and of texture-space diffusion, 8 lights at 256², under 30 s)
FIT_TARGET_MODELS = ("wrap", "tsd")


@dataclass(frozen=True)
class BenchConfig:
    """What to measure. Sizes are image sides in pixels (square images); ``repeats`` timed runs
    after one warm-up; ``passes`` are :class:`~difftrans.passes.PassOptions` fields (the
    ``difftrans fit`` defaults: 512² light maps, 128² atlas)."""

    scene: str = "skin_sphere"
    models: tuple = MODEL_NAMES
    resolutions: tuple = (128, 256, 512, 1024)
    lights: tuple = (1, 4, 16)
    lights_res: int = 256
    repeats: int = 5
    vg_res: int = 256
    vg_lights: int = 4
    fit_models: tuple = MODEL_NAMES
    fit_optimizers: tuple = ("auto", "adam", "lbfgs")  # the library default first, then the two it replaced
    fit_res: int = 256
    fit_lights: int = 8
    fit_steps: int = 300
    fit_spp: int = 64
    fit_score_spp: int = 64
    glsl: bool = True
    glsl_resolutions: tuple | None = None  # None: the forward resolutions
    truth: tuple = ((128, 64), (256, 64), (128, 4096))  # (resolution, spp) renders
    truth_repeats: int = 3  # for spp <= 256; longer renders run once
    study_spp: tuple = (64, 4096)  # the study's training and scoring spp (for the report)
    memory_models: tuple = MODEL_NAMES
    memory_res: int = 512
    memory_lights: int = 16
    memory_steps: int = 5
    target_res: int = 512
    passes: dict = field(default_factory=lambda: {"shadow_resolution": 512, "uv_resolution": 128,
                                                  "backdrop_spp": 4})
    cold_compile: bool = True  # measure compilation without JAX's persistent cache
    # the ground-truth table (:mod:`difftrans.bench.truth`)
    truth_res: int = 64
    truth_spp: int = 256
    truth_materials: tuple = ("skin1", "marble")
    adaptive_scenes: tuple = ("skin_sphere", "marble_box")
    adaptive_res: int = 64
    adaptive_cap: int = 4096
    adaptive_min: int = 256
    adaptive_folds: int = 4
    fixed_spp: int = 4096
    quick: bool = False

    @staticmethod
    def quick_config() -> BenchConfig:
        """Tiny sizes (the test suite's ``bench --quick``): seconds per model, not meaningful
        speeds."""
        return BenchConfig(resolutions=(32, 64), lights=(1, 2), lights_res=32, repeats=2,
                           vg_res=32, vg_lights=2, fit_models=("wrap",), fit_res=32,
                           fit_lights=4, fit_steps=8, fit_spp=4, fit_score_spp=4,
                           glsl_resolutions=(32,), truth=((32, 4), (32, 16)), truth_repeats=1,
                           study_spp=(4, 16), memory_models=("tsd",), memory_res=32,
                           memory_lights=2, memory_steps=2, target_res=64,
                           passes={"shadow_resolution": 64, "uv_resolution": 32, "backdrop_spp": 2},
                           cold_compile=False, truth_res=16, truth_spp=32, adaptive_scenes=(),
                           quick=True)


@contextlib.contextmanager
def _compilation_cache(enabled: bool):
    import jax

    old = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", bool(enabled) and old)
    try:
        yield
    finally:
        jax.config.update("jax_enable_compilation_cache", old)


def _log_default(msg: str):
    import sys

    print(msg, file=sys.stderr, flush=True)


def _model_bench(name: str, cfg: BenchConfig, passes, gl_ok: bool, log) -> dict:
    """Forward, value-and-gradient and GLSL timings of one model."""
    from ..render.model import prior_from_scene
    from ..render.registry import make_model
    from . import timing

    prior = prior_from_scene(timing.bench_scene(cfg.resolutions[0], 1, cfg.scene))
    model = make_model(name, prior)
    params = model.init(prior)
    inputs: dict = {}

    def get(res, n):
        if (res, n) not in inputs:
            inputs[(res, n)] = timing.bench_inputs(model, res, n, passes, cfg.scene)
        return inputs[(res, n)]

    fwd: dict = {}
    compiled: dict = {}
    for res, n in [(r, 1) for r in cfg.resolutions] + [(cfg.lights_res, n) for n in cfg.lights]:
        if (res, n) not in fwd:
            fwd[(res, n)], compiled[(res, n)] = timing.forward_point(
                model, params, get(res, n)[1], cfg.repeats, return_compiled=True)
            log(f"  {name} forward {res}² × {n} light(s): {fwd[(res, n)]['ms']:.2f} ms")
    by_res = [fwd[(r, 1)] for r in cfg.resolutions]
    by_lights = [fwd[(cfg.lights_res, n)] for n in cfg.lights]
    compiled = {k: v for k, v in compiled.items() if k == (cfg.vg_res, cfg.vg_lights)}
    vg = timing.value_and_grad_point(model, params, get(cfg.vg_res, cfg.vg_lights)[1], cfg.repeats,
                                     forward=compiled.get((cfg.vg_res, cfg.vg_lights)))
    log(f"  {name} value_and_grad {cfg.vg_res}² × {cfg.vg_lights}: {vg['ms']:.2f} ms "
        f"({vg['ratio']:.2f} × forward)")
    out = {"options": dict(model.options), "n_params": int(model.n_params(prior)),
           "passes": sorted(model.passes),
           "forward": {"by_resolution": by_res, "by_lights": by_lights,
                       "pixels_exponent": timing.loglog_slope([p["pixels"] for p in by_res],
                                                              [p["ms"] for p in by_res]),
                       "lights_exponent": timing.loglog_slope([p["lights"] for p in by_lights],
                                                              [p["ms"] for p in by_lights])},
           "value_and_grad": vg, "glsl": None}
    if gl_ok and cfg.glsl:
        out["glsl"] = _glsl_bench(model, params, cfg, get, log)
    for k in list(inputs):  # free the buffers before the next model
        del inputs[k]
    return out


def _glsl_bench(model, params, cfg: BenchConfig, get, log) -> dict:
    from . import timing
    from .glsl import GLTimer

    res_list = cfg.glsl_resolutions or cfg.resolutions
    by_res, by_lights, check = [], [], None
    for res in res_list:
        sc, inp = get(res, 1)
        t = GLTimer(model, params, inp, eta=sc.eta, boundary=sc.boundary.type,
                    roughness=sc.boundary.roughness)
        if check is None:  # the harness renders what the model renders (float tables)
            import jax

            gl_img = t.frame(1)
            ref = np.asarray(model(params, inp.buffers, jax.tree.map(lambda x: x[0], inp.lights)))
            check = float(np.abs(gl_img - ref).max() / max(float(np.abs(ref).max()), 1e-30))
        r = t.time(1, cfg.repeats)
        by_res.append(r | {"res": res, "lights": 1, "ns_per_pixel_light": r["ms"] * 1e6 / res**2})
        t.release()
        log(f"  {model.name} GLSL {res}²: {r['ms']:.2f} ms")
    sc, inp = get(cfg.lights_res, max(cfg.lights))
    t = GLTimer(model, params, inp, eta=sc.eta, boundary=sc.boundary.type,
                roughness=sc.boundary.roughness)
    for n in cfg.lights:
        r = t.time(n, cfg.repeats)
        by_lights.append(r | {"res": cfg.lights_res, "lights": n, "ms_per_light": r["ms"] / n})
    renderer = t.renderer
    t.release()
    return {"renderer": renderer, "by_resolution": by_res, "by_lights": by_lights,
            "max_rel_vs_jax": check,
            "pixels_exponent": timing.loglog_slope([p["res"] ** 2 for p in by_res], [p["ms"] for p in by_res]),
            "lights_exponent": timing.loglog_slope([p["lights"] for p in by_lights],
                                                   [p["ms"] for p in by_lights])}


def _fits(cfg: BenchConfig, passes, log) -> dict:
    """Fits of every ``fit_models`` model with every optimiser (shared ground truth)."""
    from ..fit.fitting import FitConfig, prepare_data
    from ..passes import PASSES
    from ..render.model import prior_from_scene
    from ..render.registry import make_model
    from . import timing

    sc = timing.bench_scene(cfg.fit_res, cfg.fit_lights, cfg.scene)
    prior = prior_from_scene(sc)
    models = {m: make_model(m, prior) for m in cfg.fit_models}
    need = frozenset().union(*(m.passes for m in models.values())) & PASSES
    # one fit on the scene's split at fixed-spp references: what one optimisation costs
    base = FitConfig(spp=cfg.fit_spp, score_spp=cfg.fit_score_spp, steps=cfg.fit_steps, passes=passes,
                     folds=0, adaptive=False)
    t0 = time.perf_counter()
    data = prepare_data(sc, need, base)
    prep = time.perf_counter() - t0
    out = {"res": cfg.fit_res, "lights": cfg.fit_lights, "train_lights": len(data.train),
           "spp": cfg.fit_spp, "score_spp": cfg.fit_score_spp, "step_budget": cfg.fit_steps,
           "truth_seconds": float(data.truth_seconds), "prepare_seconds": float(prep), "models": {}}
    from dataclasses import replace

    for name, model in models.items():
        out["models"][name] = {}
        for opt in cfg.fit_optimizers:
            r = timing.fit_point(model, data, replace(base, optimizer=opt))
            out["models"][name][opt] = r
            log(f"  fit {name} {opt}: {r['seconds']:.2f} s, {r['steps']} steps "
                f"({r['compile_seconds']:.2f} s first step), held-out ΔE00 {r['heldout_delta_e00']:.2f}")
    return out


def _speedups(models: dict, truth: list) -> None:
    """Add ``speedup_vs_mitsuba``: Mitsuba ms / forward ms (1 light) at each measured (res, spp)."""
    for m in models.values():
        fwd = {p["res"]: p["ms"] for p in m["forward"]["by_resolution"]}
        m["speedup_vs_mitsuba"] = [{"res": t["res"], "spp": t["spp"], "ratio": t["ms"] / fwd[t["res"]]}
                                   for t in truth if t["res"] in fwd]
        gl = {p["res"]: p["ms"] for p in (m["glsl"] or {}).get("by_resolution", [])}
        m["speedup_vs_glsl"] = [{"res": r, "ratio": gl[r] / fwd[r]} for r in sorted(gl) if r in fwd]


def _targets(result: dict, cfg: BenchConfig) -> list[dict]:
    rows = []
    for name, m in result["models"].items():
        fwd = {p["res"]: p["ms"] for p in m["forward"]["by_resolution"]}
        gl = {p["res"]: p["ms"] for p in (m["glsl"] or {}).get("by_resolution", [])}
        res = cfg.target_res
        if res in fwd and res in gl:
            rows.append({"target": "forward_vs_glsl", "model": name, "res": res, "value": fwd[res] / gl[res],
                         "limit": TARGETS["forward_vs_glsl"], "met": fwd[res] <= gl[res]})
        vg = m["value_and_grad"]["ratio"]
        rows.append({"target": "value_and_grad_ratio", "model": name, "value": vg,
                     "limit": TARGETS["value_and_grad_ratio"], "met": vg <= TARGETS["value_and_grad_ratio"]})
    for name, fits in (result.get("fit") or {}).get("models", {}).items():
        if name in FIT_TARGET_MODELS:
            for opt, f in fits.items():
                rows.append({"target": "fit_seconds", "model": name, "optimizer": opt,
                             "value": f["seconds"], "limit": TARGETS["fit_seconds"],
                             "met": f["seconds"] < TARGETS["fit_seconds"]})
    return rows


def run_bench(cfg: BenchConfig = BenchConfig(), out: str | None = None, *, md: str | None = None,
              command: str = "", log: Callable[[str], None] | None = None,
              overwrite: bool = False) -> dict:
    """Measure everything ``cfg`` asks for; write the JSON to ``out`` (and BENCHMARKS.md to ``md``,
    with its chart beside it in ``benchmarks/``) when given. Both are guarded
    (:func:`~difftrans.bench.report.json_guard`, :func:`~difftrans.bench.report.markdown_guard`):
    a file of those names that difftrans did not write is refused before the first measurement,
    unless ``overwrite``.

    Returns:
        The result dict (see the module docstring; units ms, s, MiB).
    """
    from ..passes import PassOptions
    from . import system, timing
    from .glsl import gl_available

    log = log or _log_default
    unknown = set(cfg.models) - set(MODEL_NAMES)
    if unknown:
        raise FieldError("models", f"unknown {sorted(unknown)}; choose from {', '.join(MODEL_NAMES)}.")
    # the output paths are checked before the first measurement, not after the last
    from .report import json_guard, markdown_guard

    out_guard = json_guard(out, overwrite=overwrite) if out else None
    md_guard = markdown_guard(md, overwrite=overwrite) if md else None
    passes = PassOptions(**cfg.passes)
    t_start = time.perf_counter()
    machine = system.machine_info()
    gl_ok, gl_info = gl_available() if cfg.glsl else (False, "disabled by the configuration")
    machine["gl_renderer"] = gl_info if gl_ok else None
    result = {"format": BENCH_FORMAT, "version": BENCH_VERSION,
              "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
              "command": command, "quick": cfg.quick, "machine": machine,
              "config": asdict(cfg) | {"models": list(cfg.models)},
              "units": {"time": "ms", "fit": "s", "memory": "MiB", "per_pixel": "ns per pixel per light"},
              "glsl_status": {"available": gl_ok, ("renderer" if gl_ok else "reason"): gl_info},
              "models": {}}
    phases = result["phase_seconds"] = {}
    with _compilation_cache(not cfg.cold_compile):
        for name in cfg.models:
            log(f"bench: {name}")
            t0 = time.perf_counter()
            result["models"][name] = _model_bench(name, cfg, passes, gl_ok, log)
            phases[name] = time.perf_counter() - t0
        t0 = time.perf_counter()
        result["fit"] = _fits(cfg, passes, log) if cfg.fit_models and cfg.fit_optimizers else None
        phases["fits"] = time.perf_counter() - t0
    log("bench: Mitsuba ground truth")
    t0 = time.perf_counter()
    result["mitsuba"] = []
    for res, spp in cfg.truth:
        sc = timing.bench_scene(res, 1, cfg.scene)
        r = system.time_mitsuba(sc, spp, cfg.truth_repeats if spp <= 256 else 1)
        result["mitsuba"].append(r)
        log(f"  Mitsuba {res}² {spp} spp: {r['seconds']:.2f} s")
    phases["mitsuba"] = time.perf_counter() - t0
    _speedups(result["models"], result["mitsuba"])
    log("bench: ground truth (throughput, adaptive vs fixed references)")
    t0 = time.perf_counter()
    from .truth import truth_table

    result["truth"] = truth_table(cfg, log)
    phases["truth"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for name in cfg.memory_models:
        log(f"bench: memory of a {name} fit at {cfg.memory_res}² × {cfg.memory_lights} lights")
        m = system.fit_memory(name, cfg.memory_res, cfg.memory_lights, cfg.passes, cfg.memory_steps)
        result["models"][name]["memory"] = m
        log(f"  peak {m['peak_mib']:.0f} MiB (inputs {m['inputs_mib']:.0f} MiB)")
    phases["memory"] = time.perf_counter() - t0
    for name in result["models"]:
        result["models"][name].setdefault("memory", None)
    result["targets"] = _targets(result, cfg)
    machine["load_average_end"] = system.load_average()
    result["seconds"] = time.perf_counter() - t_start
    if out:
        _write_json(result, out, out_guard)
    if md:
        from .report import write_markdown

        write_markdown(result, md, json_path=out, guard=md_guard)
    return result


def _write_json(result: dict, out: str, guard=None) -> None:
    """Write ``result`` to ``out`` atomically; through ``guard`` (recorded) when given."""
    from ..imageio import atomic_write

    def dump(tmp):
        with open(tmp, "w") as f:
            json.dump(result, f, indent=1, default=_jsonable)

    if guard is None:
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        atomic_write(out, dump)
        return
    (name,) = guard.begin([os.path.basename(out)])
    atomic_write(guard.path(name), dump)
    guard.commit([name])


def amend_bench(path: str, models: tuple = (), *, truth: bool = False, adaptive_res: int | None = None,
                md: str | None = None, command: str = "", log: Callable[[str], None] | None = None,
                overwrite: bool = False) -> dict:
    """Measure ``models`` (the per-model tables: forward, value-and-gradient, GLSL) and, with
    ``truth``, the ground-truth table, with the configuration recorded in the result at ``path``,
    and add them to it (a model already there is measured again and replaced). Each amendment is
    recorded in ``result["amendments"]`` (when, the command, what it measured, the machine's load),
    so a reader of BENCHMARKS.md sees which rows came from which run. ``adaptive_res`` overrides
    the ground-truth table's fit resolution (recorded with it).

    Returns:
        The amended result (written back to ``path``; BENCHMARKS.md to ``md`` when given).
    """
    from dataclasses import fields, replace

    from ..passes import PassOptions
    from . import system
    from .glsl import gl_available
    from .report import load_result

    log = log or _log_default
    result = load_result(path, "path")
    unknown = set(models) - set(MODEL_NAMES)
    if unknown:
        raise FieldError("models", f"unknown {sorted(unknown)}; choose from {', '.join(MODEL_NAMES)}.")
    if adaptive_res is not None and not (isinstance(adaptive_res, int) and 8 <= adaptive_res <= 1024):
        raise FieldError("adaptive_res", f"a resolution 8..1024, got {adaptive_res!r}.")
    md_guard = None
    if md:
        from .report import markdown_guard

        md_guard = markdown_guard(md, overwrite=overwrite)
    known = {f.name for f in fields(BenchConfig)}
    rec = {k: tuple(tuple(x) if isinstance(x, list) else x for x in v) if isinstance(v, list) else v
           for k, v in result["config"].items() if k in known}
    cfg = BenchConfig(**rec)
    if adaptive_res is not None:
        cfg = replace(cfg, adaptive_res=adaptive_res)
    t_start = time.perf_counter()
    gl_ok, _ = gl_available() if cfg.glsl else (False, "disabled by the configuration")
    entry = {"created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
             "command": command, "models": list(models), "truth": bool(truth),
             "load_average": system.load_average()}
    with _compilation_cache(not cfg.cold_compile):
        for name in models:
            log(f"bench: {name}")
            t0 = time.perf_counter()
            result["models"][name] = _model_bench(name, cfg, PassOptions(**cfg.passes), gl_ok, log)
            result["models"][name].setdefault("memory", None)
            result.setdefault("phase_seconds", {})[name] = time.perf_counter() - t0
    _speedups(result["models"], result.get("mitsuba", []))
    if truth:
        from .truth import truth_table

        log("bench: ground truth (throughput, adaptive vs fixed references)")
        t0 = time.perf_counter()
        result["truth"] = truth_table(cfg, log)
        result["truth"]["adaptive_res"] = cfg.adaptive_res
        result.setdefault("phase_seconds", {})["truth"] = time.perf_counter() - t0
    result["config"]["models"] = list(dict.fromkeys([*result["config"].get("models", []), *models]))
    result["targets"] = _targets(result, cfg)
    entry["seconds"] = time.perf_counter() - t_start
    entry["load_average_end"] = system.load_average()
    result.setdefault("amendments", []).append(entry)
    _write_json(result, path)
    if md:
        from .report import write_markdown

        write_markdown(result, md, json_path=path, guard=md_guard)
    return result


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, tuple | frozenset | set):
        return list(x)
    return str(x)
