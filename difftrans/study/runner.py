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

from ..errors import EnvironmentProblem, FieldError

__all__ = ["StudyConfig", "Task", "plan", "run_study", "run_task", "load_rows"]

TASK_VERSION = 3
#: the object scenes of the claim table: the first gets ``materials``, the others ``other_materials``
OBJECT_SCENES = ("skin_sphere", "bumpy_sphere", "torus", "ear_slab", "marble_box", "blob_mesh")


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
    """Sizes and scope of the sweep (``quick_config()`` is the tiny one the tests run;
    ``medium_config()`` a real sweep sized for an evening on 2 cores; the defaults are the full one:
    measured on 2 cores with 2 workers over all 44 claim cases, a claim case takes 180–1710 s of
    task time (median about 770 s; the high-albedo media, whose references need up to 1024 spp,
    the box and the sphere's 13 families the slowest), the 60 failure-mode tasks and the 8 cost
    tasks (timed alone) together about 4100 s, so the 112 tasks took 38450 s (10.7 h) of task
    time, about 5.5 h of wall time with 2 workers (an estimate: it ran in several sittings, never
    timed end to end): run it in several sittings, it resumes).

    Claim cases (one ``claim`` task each): every material of ``materials`` (None: the 11 Jensen
    presets) on ``scenes[0]``; ``other_materials`` on the other ``scenes``; ``dielectric_materials``
    on ``dielectric_scene`` (a sphere behind a rough dielectric boundary); the fog scene.

    Attributes:
        res: (width, height) of the claim table's score view; the shorter side sets every case's
            resolution (the preset's aspect is kept), e.g. 128 → 128×128, ear_slab 171×128.
        fit_res: the shorter side of the fit view (training ground truth and fits).
        spp: training ground truth samples per pixel (see the ``sensitivity`` experiment).
        score_spp / min_score_spp / target: the adaptive references' cap, first round and the
            look-interval half-width they aim for per light.
        folds: cross-validation folds by light (every light scored once).
        per_family: study candidates per model family (the registry's quick list, cheapest
            first; None: all of them).
        families: restrict the families (registry model names; None: every registered one).
        shape_families: the families fitted on the cases off ``scenes[0]`` (the other shapes;
            None: the same as on the sphere). The default leaves out the three slowest-fitting
            families (tsd, tsd_tsm, ssss: 58 % of the fit seconds of the medium sweep, cross-
            validated looks 0.13–0.31 on the sphere) so that the sweep fits its budget.
        sensitivity_families: the families of the fit-view and training-spp sensitivity rows
            (their first study candidates; None: the two probes, the cheapest family and the
            cheapest that reads the depth map). The default adds the view-dependent table, the
            family the audit found most sensitive to the fit view (issue 24).
        oracle / ceiling: run the oracle fits and the input-ceiling regressor.
        stack: how many of the best cross-validated tricks join the input ceiling's bases (their
            images per fold), so that the ceiling can draw each of them and is a bound on them.
        mitsuba_spp: Mitsuba's spp sweep per case (prefixes of the training stream).
        cost_res: the cost table's resolution (ms per frame at cost_res²).
        only_cases: restrict the claim cases (and the cost tasks to their scenes) to these
            ``scene/material`` labels (a fog case: ``fog_volume/fog``).
        failure_res / failure_score_spp: the failure-mode experiments' size and fixed references.
    """

    quick: bool = False
    medium: bool = False  # the failure modes on the quick sweep's few scenes and settings, at real sizes
    res: tuple = (128, 128)
    fit_res: int = 32
    spp: int = 32
    score_spp: int = 1024
    min_score_spp: int = 64
    target: float = 0.02
    steps: int = 200
    shadow_res: int = 512
    uv_res: int = 64
    folds: int = 4
    per_family: int | None = 1
    families: tuple | None = None
    shape_families: tuple | None = ("lambert", "wrap", "filament", "twosided", "depthmap", "preintegrated",
                                    "lut", "transmittance", "localthickness", "combined")
    sensitivity_families: tuple | None = ("wrap", "depthmap", "lut")
    oracle: bool = True
    ceiling: bool = True
    mitsuba_spp: tuple = (1, 4, 16)
    regressor: tuple = ()  # RegressorConfig overrides as (key, value) pairs
    trees: tuple = ()  # TreesConfig overrides as (key, value) pairs (the trees' input ceiling)
    stack: int = 2  # the best cross-validated tricks whose fold images join the input ceiling's bases
    cost_res: int = 512
    materials: tuple | None = None  # None: every Jensen preset (on scenes[0])
    other_materials: tuple | None = ("skin1", "skin2", "marble", "ketchup", "apple", "wholemilk")
    scenes: tuple = OBJECT_SCENES
    dielectric_scene: str | None = "marble_dielectric"
    dielectric_materials: tuple = ("marble", "skin1")
    fog_scene: str | None = "fog_volume"
    only_cases: tuple | None = None  # "scene/material" strings: only these claim cases
    failure_res: int = 32
    failure_score_spp: int = 256
    failure_steps: int = 100
    rr_material: str = "marble"

    @staticmethod
    def quick_config() -> StudyConfig:
        return StudyConfig(quick=True, res=(16, 16), fit_res=16, spp=8, score_spp=64, min_score_spp=32,
                           steps=15, shadow_res=64, uv_res=32, folds=2, per_family=1,
                           families=("lambert", "wrap", "fog"), mitsuba_spp=(1, 4),
                           regressor=(("steps", 60), ("hidden", 16), ("pixels", 2000)),
                           trees=(("max_iter", 30), ("pixels", 2000)), cost_res=32,
                           materials=("skin1",), other_materials=None, scenes=("skin_sphere",),
                           dielectric_scene=None, failure_res=16, failure_score_spp=32,
                           failure_steps=15, shape_families=None, sensitivity_families=None)

    @staticmethod
    def medium_config() -> StudyConfig:
        """skin_sphere × (skin1, marble, skimmilk) and the fog at 64² (fits at 32²), every family,
        references up to 1024 spp; the failure modes at 32² on the quick sweep's scenes. Measured:
        see RESULTS.md's cost table (about an hour on 2 cores)."""
        return StudyConfig(medium=True, res=(64, 64), fit_res=32, spp=32, score_spp=1024,
                           min_score_spp=256, steps=200, shadow_res=256, uv_res=64, folds=4,
                           mitsuba_spp=(1, 4, 16), cost_res=256, materials=("skin1", "marble", "skimmilk"),
                           other_materials=None, scenes=("skin_sphere",), dielectric_scene=None,
                           failure_res=32, failure_score_spp=256, failure_steps=100, shape_families=None)

    def claim_params(self) -> dict:
        return {"res": min(self.res), "fit_res": self.fit_res, "spp": self.spp,
                "score_spp": self.score_spp, "min_score_spp": self.min_score_spp,
                "target": self.target, "steps": self.steps, "shadow_res": self.shadow_res,
                "uv_res": self.uv_res, "folds": self.folds, "per_family": self.per_family,
                "families": list(self.families) if self.families else None, "oracle": self.oracle,
                "ceiling": self.ceiling, "mitsuba_spp": list(self.mitsuba_spp),
                "regressor": dict(self.regressor), "trees_config": dict(self.trees), "stack": self.stack,
                "cost_res": self.cost_res}

    def failure_params(self) -> dict:
        return {"res": self.failure_res, "spp": self.spp, "score_spp": self.failure_score_spp,
                "steps": self.failure_steps, "shadow_res": self.shadow_res, "uv_res": self.uv_res,
                "folds": self.folds}

    def cases(self) -> list[tuple[str, str]]:
        """(scene, material) of every claim case, in the claim table's order."""
        from ..materials import preset_names

        mats = tuple(self.materials or preset_names())
        others = tuple(m for m in (self.other_materials or mats) if self.materials is None or m in mats) or mats
        out = [(s, m) for s in self.scenes for m in (mats if s == self.scenes[0] else others)]
        if self.dielectric_scene:
            out += [(self.dielectric_scene, m) for m in self.dielectric_materials
                    if self.materials is None or m in mats]
        if self.fog_scene:
            out.append((self.fog_scene, ""))
        if self.only_cases is not None:
            keep = set(self.only_cases)
            out = [(s, m) for s, m in out if f"{s}/{m or 'fog'}" in keep]
        return out

    def command(self, out: str, only=None) -> str:
        """The ``difftrans study`` command line that reproduces this sweep (its CLI flags)."""
        base = (StudyConfig.quick_config() if self.quick else
                StudyConfig.medium_config() if self.medium else StudyConfig())
        size = ["--quick"] if self.quick else ["--medium"] if self.medium else []
        parts = ["difftrans study"] + size + [f"--out {out}"]
        if tuple(self.res) != tuple(base.res):
            parts.append(f"--res {self.res[0]} {self.res[1]}")
        if self.score_spp != base.score_spp:
            parts.append(f"--score-spp {self.score_spp}")
        parts += [f"--material {m}" for m in (self.materials or ()) if self.materials != base.materials]
        if self.other_materials is None and base.other_materials is not None:
            parts.append("--every-material")
        parts += [f"--case {c}" for c in (self.only_cases or ())]
        if tuple(self.scenes) != tuple(base.scenes):
            parts += [f"--scene {sc}" for sc in self.scenes]
        if self.families != base.families:
            parts += [f"--family {f}" for f in (self.families or ())]
        if self.shape_families is None and base.shape_families is not None:
            parts.append("--every-family")
        parts += [f"--only {k}" for k in (only or ())]
        return " ".join(parts)


#: the fit views the sensitivity rows measure (with the study's own and the claim view), at
#: most the claim view: the rows :func:`~.report.smallest_fit_view` chooses the default from
SENSITIVITY_FIT_VIEWS = (16, 32, 64, 128)


def _fit_views(cfg: StudyConfig) -> list[int]:
    return sorted({v for v in SENSITIVITY_FIT_VIEWS if v <= min(cfg.res)} | {cfg.fit_res, min(cfg.res)})


def plan(cfg: StudyConfig) -> list[Task]:
    """Every task of the sweep, in a sensible order (the claim table first)."""
    q = cfg.quick  # tiny settings lists
    few = cfg.quick or cfg.medium  # the failure modes on few scenes
    claims = _claim_tasks(cfg)
    n_first = _first_round(cfg)
    tasks, later = claims[:n_first], claims[n_first:]
    scenes = list(dict.fromkeys(s for s, _ in cfg.cases()))
    for s in scenes:  # the cost table of every scene with a claim case
        tasks.append(Task("cost", {"scene": s, "material": "", "res": cfg.cost_res,
                                   "per_family": cfg.per_family,
                                   "families": list(cfg.families) if cfg.families else None,
                                   "shadow_res": cfg.shadow_res, "uv_res": cfg.uv_res,
                                   "repeats": 3 if q else 5}))
    fp = {**cfg.failure_params(), "quick": cfg.quick}
    first = cfg.scenes[0]
    for mat in (("skin1",) if few else ("skin1", "marble")):
        tasks.append(Task("sensitivity", {**fp, "res": min(cfg.res), "score_spp": cfg.failure_score_spp,
                                          "scene": first, "material": mat,
                                          "spp_list": [4, 8] if q else [16, 32, 64],
                                          "families": (list(cfg.sensitivity_families)
                                                       if cfg.sensitivity_families else None),
                                          "fit_res_list": [min(cfg.res)] if q else _fit_views(cfg)}))
    tasks.append(Task("rr_bias", {"material": cfg.rr_material, "rr_res": 16 if q else 48,
                                  "passes": 2 if q else 8, "ref_passes": 4 if q else 128,
                                  "pass_spp": 8 if q else 32}))
    thick_scenes = ("skin_sphere",) if few else ("skin_sphere", "bumpy_sphere", "torus", "ear_slab")
    for s in thick_scenes:
        tasks.append(Task("thickness", {**fp, "scene": s, "material": "skin1",
                                        "shadow_res_list": [32, 64] if q else [64, 128, 256, 512, 1024, 2048]}))
    sm_scenes = ("skin_sphere",) if few else ("skin_sphere", "torus", "ear_slab")
    for s in sm_scenes:
        for r in ([64] if q else [64, 256, 1024]):
            tasks.append(Task("shadowmap", {**fp, "scene": s, "material": "skin1", "shadow_res": r,
                                            "bias": 0.1}))
        if not q:
            for bias in (0.0, 1.0):
                tasks.append(Task("shadowmap", {**fp, "scene": s, "material": "skin1",
                                                "shadow_res": cfg.shadow_res, "bias": bias}))
            for th in ("exact", "inside"):
                tasks.append(Task("shadowmap", {**fp, "scene": s, "material": "skin1",
                                                "shadow_res": cfg.shadow_res, "bias": 0.1, "thickness": th}))
    if cfg.fog_scene:
        tasks.append(Task("fog_encoding", {**fp, "scene": cfg.fog_scene, "material": "",
                                           "bits_list": [12, 21] if q else [12, 15, 18, 21],
                                           "backdrop_spp": 8 if q else 64}))
    uv_cases = ([("skin_sphere", "default")] if few else
                [("skin_sphere", "default"), ("skin_sphere", "spherical"), ("blob_mesh", "default")])
    edge_cases = ([("dilate", True)] if q else
                  [("dilate", True), ("dilate", False), ("chart", True), ("normalize", True), ("none", True)])
    for s, uv in uv_cases:
        for edge, stretch in edge_cases:
            tasks.append(Task("tsd_uv", {**fp, "scene": s, "material": "skin1", "uv": uv, "edge": edge,
                                         "stretch": stretch}))
    for uv_res in (() if q else tuple(r for r in (32, 64, 128, 256) if r != cfg.uv_res)):  # atlas resolution
        tasks.append(Task("tsd_uv", {**fp, "scene": "skin_sphere", "material": "skin1", "uv": "default",
                                     "edge": "dilate", "stretch": True, "uv_res": uv_res}))
    from .cases import families

    fams = [f.name for f in families("object", 1, cfg.families)]
    for fam in (fams[1:2] if few else fams):
        tasks.append(Task("restarts", {**fp, "scene": first, "material": "skin1", "family": fam,
                                       "restarts": 2 if q else 3, "folds": 2}))
    return tasks + later


def _case_families(cfg: StudyConfig, scene: str) -> list | None:
    """The families fitted on ``scene``'s claim cases (see :attr:`StudyConfig.shape_families`)."""
    fams = list(cfg.families) if cfg.families else None
    if scene == cfg.scenes[0] or scene in (cfg.dielectric_scene, cfg.fog_scene) or cfg.shape_families is None:
        return fams
    keep = [f for f in (fams or cfg.shape_families) if f in cfg.shape_families]
    return keep or fams


def _claim_tasks(cfg: StudyConfig) -> list[Task]:
    """The claim tasks in the order they run: round-robin over the scenes (sphere, the other
    shapes, the dielectric, the fog), so that an interrupted sweep has covered every scene."""
    cp = cfg.claim_params()
    by_scene: dict[str, list[Task]] = {}
    for s, m in cfg.cases():
        by_scene.setdefault(s, []).append(
            Task("claim", {**cp, "families": _case_families(cfg, s), "scene": s, "material": m,
                           "quick": cfg.quick}))
    queues = list(by_scene.values())
    out = []
    while any(queues):
        for qu in queues:
            if qu:
                out.append(qu.pop(0))
    return out


def _first_round(cfg: StudyConfig) -> int:
    """How many claim tasks run before the failure-mode tasks: one per scene (the sphere's first
    two materials), so that a sweep cut short still reports every experiment. (The cost tasks sit
    beside the failure modes in the plan but run before all of them, alone: see :data:`ALONE`.)"""
    cases = cfg.cases()
    return min(len(cases), len({s for s, _ in cases}) + 1)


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
    """The rows of every finished task, each stamped with its task's key (``task``)."""
    rows = []
    for t in tasks:
        for r in _done(out, t) or []:
            rows.append({**r, "task": t.key})
    return rows


#: seconds to wait for the Dask scheduler's port before the sweep starts (a refused connection
#: answers at once; an address that drops packets would otherwise hang for Dask's 30 s)
SCHEDULER_TIMEOUT = 5.0


def check_scheduler(address) -> str:
    """``address`` (``tcp://host:port``) if its port answers; FieldError naming ``scheduler`` for a
    malformed address, :class:`~difftrans.errors.EnvironmentProblem` for one nothing answers at
    (checked before any task runs, so a typo costs seconds, not the cost phase)."""
    import socket
    from urllib.parse import urlsplit

    if not isinstance(address, str) or "://" not in address:
        raise FieldError("scheduler", f"a Dask scheduler address tcp://HOST:PORT, got {address!r}.")
    parts = urlsplit(address)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme not in ("tcp", "tls") or not parts.hostname or port is None:
        raise FieldError("scheduler", f"a Dask scheduler address tcp://HOST:PORT, got {address!r}.")
    try:
        socket.create_connection((parts.hostname, port), timeout=SCHEDULER_TIMEOUT).close()
    except OSError as exc:
        raise EnvironmentProblem("scheduler", f"nothing answers at {address!r} ({exc.strerror or exc}); "
                                 "start it (`dask scheduler`) or check the address.") from None
    return address


def _execute(todo: list[Task], out: str, workers: int, scheduler: str | None, progress, fn=None):
    """Yield task results as they finish (``fn``: the task runner, :func:`run_task`)."""
    fn = fn or run_task
    if not todo:
        return
    payload = [t.to_dict() for t in todo]
    if scheduler:
        from distributed import Client, as_completed

        try:
            client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT * 6:.0f}s")
        except (OSError, TimeoutError) as exc:
            raise EnvironmentProblem("scheduler", f"could not connect to {scheduler!r} ({exc}); check "
                                     "that the scheduler is running and reachable.") from None
        with client:
            futures = client.map(fn, payload, out=out, pure=False)
            keys = {f.key: Task(p["kind"], p["params"]).key for f, p in zip(futures, payload, strict=True)}
            for fut in as_completed(futures):
                try:
                    res = fut.result()
                except Exception as exc:  # e.g. KilledWorker: the task crashed its workers
                    res = {"key": keys[fut.key], "error": f"{type(exc).__name__}: {exc}"}
                yield res
                progress.update(1)
        return
    if workers <= 0:
        for p in payload:
            yield fn(p, out)
            progress.update(1)
        return
    yield from _pool_rounds(payload, out, workers, progress, fn)


#: how many pool crashes a task may be caught in before it runs alone (then one crash fails it)
CRASH_ROUNDS = 2


def _pool_rounds(payload: list, out: str, workers: int, progress, fn):
    """Run the tasks on a spawn process pool; when a worker process dies (a segfault in a native
    library, the OOM killer) the pool is broken and every unfinished task with it: those run
    again in a fresh pool, and a task caught in :data:`CRASH_ROUNDS` crashes runs alone, where a
    crash is its own and fails only it (an ``error`` result), so one crashing task cannot stop
    the sweep."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")  # JAX and Dr.Jit keep threads a fork would break
    key = lambda p: Task(p["kind"], p["params"]).key  # noqa: E731
    caught: dict[str, int] = {}
    pending = list(payload)
    while pending:
        alone = [p for p in pending if caught.get(key(p), 0) >= CRASH_ROUNDS]
        batch = [alone[0]] if alone else pending
        pending = [p for p in pending if p not in batch]
        broken = []
        with ProcessPoolExecutor(max_workers=1 if alone else workers, mp_context=ctx) as pool:
            futures = {pool.submit(fn, p, out): p for p in batch}
            for fut in as_completed(futures):
                try:
                    res = fut.result()
                except BrokenProcessPool:
                    broken.append(futures[fut])
                    continue
                yield res
                progress.update(1)
        for p in broken:
            if alone:
                yield {"key": key(p), "error": "the worker process died running this task alone "
                       f"(after {CRASH_ROUNDS} pool crashes with it; a native crash or out of memory)"}
                progress.update(1)
            else:
                caught[key(p)] = caught.get(key(p), 0) + 1
                pending.append(p)


def _whole(name: str, v, lo: int) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise FieldError(name, f"must be a whole number >= {lo}, got {v!r}.")


def _check_config(cfg: StudyConfig, workers: int | None) -> None:
    """Every setting of the sweep, before the first task (a bad material would otherwise fail
    each of its tasks, one after the other, and the sweep would report it at the end)."""
    from dataclasses import replace

    from ..materials import preset_names
    from ..scene import preset_scenes

    known = preset_names()
    for name, mats in (("materials", cfg.materials), ("other_materials", cfg.other_materials),
                       ("dielectric_materials", cfg.dielectric_materials)):
        if mats is None:
            continue
        if isinstance(mats, str) or not all(isinstance(m, str) for m in mats) or not mats:
            raise FieldError(name, f"expected a list of material names, got {mats!r}.")
        bad = [m for m in mats if m not in known]
        if bad:
            raise FieldError(name, f"unknown material(s) {', '.join(map(repr, bad))}; choose from "
                             f"{', '.join(known)}.")
    scenes = list(cfg.scenes) + [s for s in (cfg.dielectric_scene, cfg.fog_scene) if s]
    bad = [s for s in scenes if s not in preset_scenes()]
    if bad:
        raise FieldError("scenes", f"unknown preset(s) {', '.join(map(repr, bad))}; choose from "
                         f"{', '.join(preset_scenes())}.")
    if cfg.only_cases is not None:
        known_cases = {f"{s}/{m or 'fog'}" for s, m in replace(cfg, only_cases=None).cases()}
        bad = [c for c in cfg.only_cases if c not in known_cases]
        if bad or not cfg.only_cases:
            raise FieldError("only_cases", f"unknown case(s) {bad!r}; the sweep's cases are "
                             f"{', '.join(sorted(known_cases))}.")
    for name, fams, alt in (("families", cfg.families, ""),
                            ("sensitivity_families", cfg.sensitivity_families, ", or None for the two probes")):
        if fams is not None:
            from ..render.registry import MODELS

            bad = [f for f in fams if f not in MODELS]
            if bad or not fams:
                raise FieldError(name, f"unknown model(s) {bad!r}; choose from {', '.join(MODELS)}{alt}.")
    if len(cfg.res) != 2:
        raise FieldError("res", f"expected (width, height), got {cfg.res!r}.")
    for v in cfg.res:
        _whole("res", v, 8)
    for name, lo in (("fit_res", 8), ("spp", 1), ("score_spp", 2), ("min_score_spp", 2), ("steps", 1),
                     ("shadow_res", 16), ("uv_res", 16), ("folds", 2), ("cost_res", 8),
                     ("failure_res", 8), ("failure_score_spp", 2), ("failure_steps", 1)):
        _whole(name, getattr(cfg, name), lo)
    if cfg.per_family is not None:
        _whole("per_family", cfg.per_family, 1)
    if not (isinstance(cfg.target, int | float) and 0 < cfg.target < 1):
        raise FieldError("target", f"the look interval's half-width must be in (0, 1), got {cfg.target!r}.")
    if workers is not None:
        _whole("workers", workers, 0)


#: experiment kinds whose rows time this machine (ms per frame at 512²): they run first, one at a
#: time, with nothing else running. Under the sweep's 2 workers on 2 cores the cost tasks measured
#: lut at 30.5 ms per frame on the sphere, against 12.1 ms alone (BENCHMARKS.md).
ALONE = frozenset({"cost"})


def _phases(todo: list[Task], workers: int, scheduler: str | None) -> list[tuple]:
    """(tasks, workers, scheduler) in the order they run: the :data:`ALONE` kinds first, one at a
    time in one worker process on this machine (in this process when ``workers`` is 0; never on a
    Dask cluster), then every other task on the pool or the scheduler."""
    alone = [t for t in todo if t.kind in ALONE]
    rest = [t for t in todo if t.kind not in ALONE]
    phases = ((alone, min(workers, 1), None), (rest, workers, scheduler))
    return [(b, n, sch) for b, n, sch in phases if b]


def run_study(out: str, cfg: StudyConfig | None = None, *, workers: int | None = None,
              scheduler: str | None = None, only: list[str] | None = None,
              report_only: bool = False, overwrite: bool = False) -> dict:
    """Run (or resume) the sweep and write the table, charts and RESULTS.md under ``out``.

    ``out`` is guarded like every output folder (:class:`difftrans.imageio.OutputFolder`, shared:
    it may hold the user's other files, e.g. notebooks): a file of one of the report's names that
    difftrans did not write is refused before any task runs, unless ``overwrite``.

    Args:
        workers: local worker processes (default: 1 per 2 CPU cores; 0 runs in this process).
        scheduler: address of an existing Dask scheduler (``tcp://host:8786``) to run tasks on
            (the cost tasks still run here, first and alone: they time this machine).
        only: restrict to these experiment kinds.
        report_only: run nothing; write the table, charts and RESULTS.md from the finished
            tasks (RESULTS.md then says how much of the sweep they cover and what the rest costs).

    Returns:
        {"tasks", "done", "computed", "failed", "table", "results_md", "charts"}.
    """
    from tqdm.auto import tqdm

    from .. import imageio
    from . import charts, report

    cfg = cfg or StudyConfig()
    _check_config(cfg, workers)
    tasks = plan(cfg)
    if only:
        unknown = set(only) - {t.kind for t in tasks}
        if unknown:
            raise FieldError("only", f"unknown experiment(s) {sorted(unknown)}.")
        tasks = [t for t in tasks if t.kind in only]
    if scheduler is not None and not report_only:
        check_scheduler(scheduler)
    folder = imageio.OutputFolder(out, "study", overwrite=overwrite, field="out", shared=True)
    names = folder.check_names(list(report.TABLE_FILES) + [report.RESULTS_FILE]
                               + [f"{charts.CHARTS_DIR}/{c}" for c in charts.CHARTS])
    os.makedirs(out, exist_ok=True)
    todo = [t for t in tasks if _done(out, t) is None]
    n_todo = len(todo)
    if report_only:
        todo = []
    if workers is None:
        workers = max(1, (os.cpu_count() or 2) // 2)
    failed = []
    with tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc="study", unit="task",
              disable=None) as bar:
        for batch, n, sched in _phases(todo, workers, scheduler):
            for res in _execute(batch, out, n, sched, bar):
                if "error" in res:
                    failed.append(res)
    rows = load_rows(out, tasks)
    folder.begin(names)
    table = report.write_table(rows, out)
    chart_files = charts.make_charts(table, os.path.join(out, charts.CHARTS_DIR))
    md = report.write_results_md(table, out, cfg, chart_files, failed, command=cfg.command(out, only),
                                 status=report.sweep_status(table, tasks))
    folder.commit(list(report.TABLE_FILES) + [report.RESULTS_FILE]
                  + [f"{charts.CHARTS_DIR}/{os.path.basename(p)}" for p in chart_files if p])
    return {"tasks": len(tasks), "done": len(tasks) - n_todo, "computed": len(todo) - len(failed),
            "failed": failed, "table": os.path.join(out, "results.csv"), "results_md": md,
            "charts": chart_files}
