"""The study runner: plan a sweep of tasks, run them on a process pool or a Dask cluster, resume
from cached task results, and write the results table, the charts and RESULTS.md.

Each task (one experiment with its parameters, see :mod:`difftrans.study.experiments`) stores its
rows in ``<out>/tasks/<key>.json`` when it finishes (atomically), so a sweep that is interrupted
and restarted recomputes nothing already done; ground truth and passes are in the render cache
as always. A task that raises is reported (``<key>.error.txt``) and the sweep goes on.

Outputs under ``<out>``: ``results.csv``, ``results.parquet``, ``results.json`` (one row per
measurement, an ``experiment`` column tells which), ``charts/*.png`` and ``RESULTS.md``.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field

__all__ = ["StudyConfig", "Task", "plan", "run_study", "run_task", "load_rows"]

TASK_VERSION = 1
OBJECT_SCENES = ("skin_sphere", "bumpy_sphere", "ear_slab", "torus", "blob_mesh")


@dataclass(frozen=True)
class Task:
    kind: str
    params: dict = field(hash=False)

    @property
    def key(self) -> str:
        blob = json.dumps({"v": TASK_VERSION, "kind": self.kind, "params": self.params}, sort_keys=True)
        return f"{self.kind}-{hashlib.sha256(blob.encode()).hexdigest()[:16]}"

    def to_dict(self) -> dict:
        return {"kind": self.kind, "params": self.params}


@dataclass(frozen=True)
class StudyConfig:
    """Sizes of the sweep. ``quick`` is the tiny version the test suite runs end to end."""

    quick: bool = False
    res: tuple = (48, 48)
    spp: int = 64
    score_spp: int = 4096
    steps: int = 200
    shadow_res: int = 256
    uv_res: int = 128
    materials: tuple | None = None  # None: every Jensen preset (on the default scene)
    #: materials of the other scenes (None: ``materials``); two contrasting ones keep the full
    #: sweep to an evening on two cores (skin: short red mean free path; marble: long, bluish)
    other_materials: tuple | None = ("skin1", "marble")
    scenes: tuple = OBJECT_SCENES

    @staticmethod
    def quick_config() -> StudyConfig:
        return StudyConfig(quick=True, res=(16, 16), spp=8, score_spp=16, steps=15, shadow_res=64,
                           uv_res=32, materials=("skin1",), other_materials=None,
                           scenes=("skin_sphere",))

    def base(self) -> dict:
        d = {"res": list(self.res), "spp": self.spp, "score_spp": self.score_spp, "steps": self.steps,
             "shadow_res": self.shadow_res, "uv_res": self.uv_res, "quick": self.quick}
        if self.quick:
            d["n_lights"] = 4
        return d


def plan(cfg: StudyConfig) -> list[Task]:
    """Every task of the sweep, in a sensible order (the claim table first)."""
    from ..materials import preset_names

    b = cfg.base()
    mats = cfg.materials or tuple(preset_names())
    # the default scene gets the full auto candidate list (ramps 2…32, 1–3 Gaussians); the other
    # scene × material cases the shorter one (ramps 2, 8; 1–2 Gaussians), to keep the sweep to hours
    others = tuple(m for m in (cfg.other_materials or mats) if cfg.materials is None or m in mats) or mats
    tasks = [Task("claim", {**b, "scene": s, "material": m,
                            "candidates": "full" if s == "skin_sphere" else "quick"})
             for s in cfg.scenes for m in (mats if s == "skin_sphere" else others)]
    tasks.append(Task("claim", {**b, "scene": "fog_volume", "material": ""}))
    q = cfg.quick
    spp_list = [1, 4] if q else [1, 4, 16, 64, 256, 1024]
    tasks.append(Task("mitsuba_spp", {**b, "scene": "skin_sphere", "material": "skin1",
                                      "spp_list": spp_list, "repeats": 1 if q else 3}))
    res_list = [32, 64] if q else [64, 128, 256, 512, 1024, 2048]
    for s in (("skin_sphere", "torus") if q else ("skin_sphere", "bumpy_sphere", "torus", "ear_slab")):
        tasks.append(Task("thickness", {**b, "scene": s, "material": "skin1", "shadow_res_list": res_list}))
    sm_res = [64] if q else [64, 256, 1024, 2048]
    biases = [0.1] if q else [0.0, 0.1, 1.0]
    for s in (("skin_sphere",) if q else ("skin_sphere", "torus")):
        for r in sm_res:
            tasks.append(Task("shadowmap", {**b, "scene": s, "material": "skin1", "shadow_res": r, "bias": 0.1}))
        for bias in biases:
            if bias != 0.1:
                tasks.append(Task("shadowmap", {**b, "scene": s, "material": "skin1",
                                                "shadow_res": cfg.shadow_res, "bias": bias}))
        if not q:
            for th in ("exact", "inside"):
                tasks.append(Task("shadowmap", {**b, "scene": s, "material": "skin1",
                                                "shadow_res": cfg.shadow_res, "bias": 0.1, "thickness": th}))
    tasks.append(Task("fog_encoding", {**b, "scene": "fog_volume", "material": "",
                                       "bits_list": [12, 21] if q else [12, 15, 18, 21],
                                       "backdrop_spp": 8 if q else 64}))
    uv_cases = ([("skin_sphere", "default")] if q else
                [("skin_sphere", "default"), ("skin_sphere", "spherical"), ("blob_mesh", "default")])
    edge_cases = ([("dilate", True)] if q else
                  [("dilate", True), ("dilate", False), ("chart", True), ("normalize", True), ("none", True)])
    for s, uv in uv_cases:
        for edge, stretch in edge_cases:
            tasks.append(Task("tsd_uv", {**b, "scene": s, "material": "skin1", "uv": uv, "edge": edge,
                                         "stretch": stretch}))
    for m in (("lambert", "wrap") if q else ("lambert", "wrap", "depthmap", "tsd", "combined", "preintegrated")):
        tasks.append(Task("light_direction", {**b, "scene": "skin_sphere", "material": "skin1", "model": m}))
    for m in (("wrap",) if q else ("wrap", "depthmap", "tsd")):
        for spp in ((4, 8) if q else (16, 64, 256)):
            tasks.append(Task("gt_noise", {**b, "scene": "skin_sphere", "material": "skin1", "model": m,
                                           "train_spp": spp}))
    for m in (("wrap",) if q else ("wrap", "depthmap", "tsd", "preintegrated")):
        tasks.append(Task("restarts", {**b, "scene": "skin_sphere", "material": "skin1", "model": m,
                                       "restarts": 2 if q else 4}))
    return tasks


def run_task(task: dict, out: str) -> dict:
    """Run one task (in any process) and store its rows; returns {"key", "rows"} or {"key", "error"}."""
    import traceback

    from .. import imageio
    from .._env import enable_jax_compilation_cache
    from .experiments import run_experiment

    enable_jax_compilation_cache()

    t = Task(task["kind"], task["params"])
    folder = os.path.join(out, "tasks")
    os.makedirs(folder, exist_ok=True)
    try:
        rows = run_experiment(t.kind, t.params)
    except Exception as exc:  # a failed task must not stop the sweep; its error is kept
        msg = f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"
        imageio.atomic_write(os.path.join(folder, f"{t.key}.error.txt"), lambda tmp: open(tmp, "w").write(msg))
        return {"key": t.key, "error": f"{type(exc).__name__}: {exc}"}
    imageio.write_json(os.path.join(folder, f"{t.key}.json"), {"task": t.to_dict(), "rows": rows})
    err = os.path.join(folder, f"{t.key}.error.txt")
    if os.path.exists(err):
        os.unlink(err)
    return {"key": t.key, "rows": rows}


def _done(out: str, task: Task) -> list[dict] | None:
    path = os.path.join(out, "tasks", f"{task.key}.json")
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as f:
            return json.load(f)["rows"]
    except (OSError, ValueError, KeyError):
        return None


def load_rows(out: str, tasks: list[Task]) -> list[dict]:
    rows = []
    for t in tasks:
        r = _done(out, t)
        if r:
            rows += r
    return rows


def _execute(todo: list[Task], out: str, workers: int, scheduler: str | None, progress):
    """Yield task results as they finish."""
    if not todo:
        return
    payload = [t.to_dict() for t in todo]
    if scheduler:
        from distributed import Client, as_completed

        with Client(scheduler) as client:
            futures = client.map(run_task, payload, out=out, pure=False)
            for fut in as_completed(futures):
                yield fut.result()
                progress.update(1)
        return
    if workers <= 0:
        for p in payload:
            yield run_task(p, out)
            progress.update(1)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # spawn: JAX and Dr.Jit keep threads that a fork would copy in a broken state
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_task, p, out) for p in payload]
        for fut in as_completed(futures):
            yield fut.result()
            progress.update(1)


def run_study(out: str, cfg: StudyConfig | None = None, *, workers: int | None = None,
              scheduler: str | None = None, only: list[str] | None = None) -> dict:
    """Run (or resume) the sweep and write the table, charts and RESULTS.md under ``out``.

    Args:
        workers: local worker processes (default: 1 per 2 CPU cores; 0 runs in this process).
        scheduler: address of an existing Dask scheduler (``tcp://host:8786``) to run tasks on.
        only: restrict to these experiment kinds.

    Returns:
        {"tasks", "done", "computed", "failed", "table", "results_md", "charts"}.
    """
    from tqdm.auto import tqdm

    from . import charts, report

    cfg = cfg or StudyConfig()
    tasks = plan(cfg)
    if only:
        unknown = set(only) - {t.kind for t in tasks}
        if unknown:
            raise ValueError(f"only: unknown experiment(s) {sorted(unknown)}.")
        tasks = [t for t in tasks if t.kind in only]
    os.makedirs(out, exist_ok=True)
    todo = [t for t in tasks if _done(out, t) is None]
    if workers is None:
        workers = max(1, (os.cpu_count() or 2) // 2)
    failed = []
    with tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc="study", unit="task",
              disable=None) as bar:
        for res in _execute(todo, out, workers, scheduler, bar):
            if "error" in res:
                failed.append(res)
    rows = load_rows(out, tasks)
    table = report.write_table(rows, out)
    chart_files = charts.make_charts(table, os.path.join(out, "charts"))
    md = report.write_results_md(table, out, cfg, chart_files, failed)
    return {"tasks": len(tasks), "done": len(tasks) - len(todo), "computed": len(todo) - len(failed),
            "failed": failed, "table": os.path.join(out, "results.csv"), "results_md": md,
            "charts": chart_files}
