"""`difftrans study --quick` end to end: the table's columns, every chart, RESULTS.md computed from
the rows, resuming an interrupted sweep without recomputation, the Dask path, and the plan's scope."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from difftrans.study import StudyConfig, plan, run_study
from difftrans.study import report as R
from difftrans.study.charts import CHARTS
from tests.study.quick import shared_quick_sweep

QUICK = StudyConfig.quick_config()

# the columns every row of an experiment must have, finite
COLUMNS = {
    "claim": ["look", "look_lo", "look_hi", "de", "de_lo", "de_hi", "de00", "jnd_share", "flip",
              "ceiling", "look_front", "n_params", "forward_ms"],
    "oracle": ["look", "look_lo", "look_hi", "cv_look", "gap"],
    "input_ceiling": ["look", "look_lo", "look_hi", "de", "n_features"],
    "mitsuba": ["spp", "ms_frame", "de", "look"],
    "case": ["truth_seconds", "fit_seconds", "oracle_seconds", "ceiling_seconds", "case_seconds",
             "ns_per_sample", "score_spp_min"],
    "cost": ["jax_ms", "n_params"],
    "sensitivity": ["train_spp", "fit_res", "look", "look_lo", "look_hi"],
    "rr_bias": ["zeros", "dark_ratio", "bright_ratio", "band_ratio"],
    "thickness": ["shadow_res", "sampling_error_mm", "technique_error_mm", "total_error_mm"],
    "shadowmap": ["shadow_res", "bias", "look", "look_lo", "de"],
    "fog_encoding": ["bits", "thickness_rmse_mm", "de00", "step_mm"],
    "tsd_uv": ["look", "de00_rest", "seam_share", "uv_res"],
    "restarts": ["de00_min", "de00_max", "de00_std"],
}
TIMING = {"forward_ms", "fit_seconds", "task_seconds", "jax_ms", "glsl_ms", "jax_compile_ms",
          "ms_frame", "ns_per_sample", "seconds"}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    return shared_quick_sweep(tmp_path_factory)


@pytest.fixture(scope="module")
def table(quick_run):
    return pd.read_csv(os.path.join(quick_run, "results.csv"))


def test_quick_study_produces_table_and_every_chart(quick_run, table):
    assert set(COLUMNS) == set(table["experiment"]), set(table["experiment"])
    for exp, cols in COLUMNS.items():
        sub = table[table["experiment"] == exp]
        assert len(sub) > 0, exp
        for c in cols:
            assert c in sub, (exp, c)
            assert np.isfinite(sub[c].astype(float)).all(), (exp, c)
    for name in CHARTS:
        assert os.path.getsize(os.path.join(quick_run, "charts", name)) > 1000, name
    assert os.path.isfile(os.path.join(quick_run, "results.parquet"))
    claim = table[table["experiment"] == "claim"]
    assert set(claim["case"]) == {"skin_sphere/skin1", "fog_volume/fog"}
    for case, rows in claim.groupby("case"):
        # one baseline (look 0 against itself), one auto row repeating the candidate it chose
        base = rows[rows["role"] == "baseline"]
        assert len(base) == 1 and abs(float(base["look"].iloc[0])) < 1e-9, case
        auto = rows[rows["role"] == "auto"].iloc[0]
        chosen = rows[(rows["model"] == auto["auto_choice"]) & (rows["role"] != "auto")].iloc[0]
        assert auto["look"] == chosen["look"] and auto["de"] == chosen["de"]
        assert bool(chosen["chosen"])
        # intervals bracket their estimates; every light scored once (n_lights = the ring + above)
        assert (rows["look_lo"] <= rows["look"] + 1e-9).all() and (rows["look"] <= rows["look_hi"] + 1e-9).all()
        assert (rows["n_lights"] == 9).all()
    # the case row: its references' spp per light, and why each stopped
    case = table[table["experiment"] == "case"]
    for _, r in case.iterrows():
        assert len(str(r["score_spp"]).split()) == r["n_lights"] == len(str(r["stopped"]).split())
    # Mitsuba's error falls with spp; its time grows with it
    m = table[table["experiment"] == "mitsuba"].sort_values(["case", "spp"])
    for _, rows in m.groupby("case"):
        assert rows["de"].iloc[-1] < rows["de"].iloc[0] and rows["ms_frame"].is_monotonic_increasing


def test_results_md_conclusion_is_computed_from_the_rows(quick_run, table, tmp_path):
    md = open(os.path.join(quick_run, "RESULTS.md")).read()
    summary = R.claim_summary(table)
    sentence = R.conclusion(summary)
    assert "## Conclusion" in md and sentence in md
    assert "difftrans study --quick --out" in md
    # every oracle row side by side with its cross-validated look, per case
    for _, r in table[table["experiment"] == "oracle"].iterrows():
        assert f"| {r['case']} | {r['family']} | {r['model']} | {r['cv_look']:.2f} [" in md, r["model"]
    obj = next(s for s in summary if s["kind"] == "object")
    # the sentence follows the rows, not the quick run's (noisy) values: a best object trick whose
    # interval stays below 0.9 under a ceiling that allows it is counted as not reaching it ...
    t0 = table.copy()
    sel0 = (t0["experiment"] == "claim") & (t0["case"] == obj["case"]) & (t0["model"] == obj["best"])
    t0.loc[sel0, ["look", "look_lo", "look_hi"]] = [0.6, 0.5, 0.7]
    t0.loc[t0["case"] == obj["case"], "ceiling"] = 0.99
    assert "in 0 of the 1 case" in R.conclusion(R.claim_summary(t0))
    # ... and one whose interval clears 0.9 (and its ceiling allow it) as reaching it
    t2 = table.copy()
    sel = (t2["experiment"] == "claim") & (t2["case"] == obj["case"]) & (t2["model"] == obj["best"])
    t2.loc[sel, ["look", "look_lo", "look_hi"]] = [0.97, 0.95, 0.99]
    t2.loc[t2["case"] == obj["case"], "ceiling"] = 0.99
    s2 = R.conclusion(R.claim_summary(t2))
    assert "in 1 of the 1 case" in s2 and f"The claim holds for: {obj['case']}" in s2
    # a ceiling below 0.9 moves the case to the list apart
    t3 = table.copy()
    t3.loc[t3["case"] == obj["case"], "ceiling"] = 0.5
    s3 = R.conclusion(R.claim_summary(t3))
    assert "in 0 of the 0 cases" in s3 and "ceiling is below 0.9" in s3
    # RESULTS.md from the edited table carries the new sentence, and the verdict column follows
    path = R.write_results_md(t2, str(tmp_path), QUICK, [], [])
    text = open(path).read()
    assert s2 in text and "| **yes** |" in text


def test_moonshot_and_frontier_from_rows(table):
    summary = R.claim_summary(table)
    for s in summary:
        m = s["moonshot"]
        assert m["reached"] == (m["short"] == 0.0)
        assert not m["reached"] or m["look"] >= 0.9
    front = R.frontier(table)
    assert front, "no frontier rows"
    for case in {f["case"] for f in front}:
        rows = sorted((f for f in front if f["case"] == case), key=lambda f: f["ms"])
        assert all(b["de"] < a["de"] for a, b in zip(rows, rows[1:], strict=False))  # a frontier
        assert all(np.isfinite(f["mitsuba_spp"]) and f["mitsuba_spp"] > 0 for f in rows)


def _seeded_sweep(quick_run, out, keep_task) -> list:
    """A new sweep folder ``out`` holding the quick sweep's finished tasks that ``keep_task`` keeps."""
    import shutil

    (out / "tasks").mkdir(parents=True)
    keep = [t for t in plan(QUICK) if keep_task(t)]
    for t in keep:
        shutil.copy(os.path.join(quick_run, "tasks", f"{t.key}.json"), out / "tasks")
    return keep


def test_interrupted_sweep_resumes_without_recomputing(quick_run, tmp_path, monkeypatch):
    """Copy two finished task files into a new sweep folder, kill the sweep during its second
    computed task, restart: finished tasks are neither recomputed nor touched."""
    import difftrans.study.experiments as ex

    tasks = plan(QUICK)
    out = tmp_path / "resume"
    keep = _seeded_sweep(quick_run, out, lambda t: t.kind in ("thickness", "fog_encoding"))
    before = {f: os.path.getmtime(out / "tasks" / f) for f in os.listdir(out / "tasks")}
    calls = []
    real = ex.run_experiment

    def counting(kind, params):
        calls.append(kind)
        if len(calls) == 2:
            raise KeyboardInterrupt  # the sweep is killed during its second computed task
        return real(kind, params)

    monkeypatch.setattr(ex, "run_experiment", counting)
    only = ["thickness", "fog_encoding", "rr_bias", "cost"]
    todo = [t.kind for t in tasks if t.kind in only and t not in keep]
    with pytest.raises(KeyboardInterrupt):
        run_study(str(out), QUICK, workers=0, only=only)
    assert calls == todo[:2]
    calls.clear()
    monkeypatch.setattr(ex, "run_experiment", lambda k, p: (calls.append(k), real(k, p))[1])
    info = run_study(str(out), QUICK, workers=0, only=only)
    assert calls == todo[1:], calls  # the first computed task finished before the kill
    assert info["done"] == len(keep) + 1 and info["computed"] == len(todo) - 1
    for f, m in before.items():
        assert os.path.getmtime(out / "tasks" / f) == m


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_claim_table(quick_run, tmp_path):
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        # the fog case: every kind of claim row, in a third of the object case's time
        info = run_study(str(tmp_path / "dask"), replace(QUICK, only_cases=("fog_volume/fog",)),
                         scheduler=cl.scheduler_address, only=["claim"])
    assert not info["failed"], info["failed"]
    a = pd.read_csv(os.path.join(quick_run, "results.csv"))
    b = pd.read_csv(info["table"])
    kinds = set(b["experiment"])
    assert kinds == {"claim", "oracle", "input_ceiling", "mitsuba", "case"}
    a = a[a["experiment"].isin(kinds) & (a["case"] == "fog_volume/fog")]
    keys = ["experiment", "case", "model", "role", "spp"]
    cols = [c for c in a.columns if c in b and a[c].dtype.kind == "f" and c not in TIMING
            and "seconds" not in c]
    a = a.sort_values(keys).reset_index(drop=True)
    b = b.sort_values(keys).reset_index(drop=True)
    assert len(a) == len(b) and list(a["model"]) == list(b["model"])
    for c in cols:  # fits, fixed-seed renders and the bootstrap are deterministic: only timings differ
        np.testing.assert_allclose(a[c], b[c], rtol=1e-4, atol=1e-5, err_msg=c)


def test_plan_scope_and_config_checks():
    from difftrans.materials import preset_names
    from difftrans.study.runner import OBJECT_SCENES

    def cases(cfg):
        return {(t.params["scene"], t.params["material"]) for t in plan(cfg) if t.kind == "claim"}

    mats = set(preset_names())
    default = cases(StudyConfig())
    assert {m for s, m in default if s == "skin_sphere"} == mats
    six = {"skin1", "skin2", "marble", "ketchup", "apple", "wholemilk"}
    for s in OBJECT_SCENES[1:]:
        assert {m for sc, m in default if sc == s} == six
    assert {m for s, m in default if s == "marble_dielectric"} == {"skin1", "marble"}
    assert ("fog_volume", "") in default
    assert len(default) == 11 + 5 * 6 + 2 + 1
    # every claim task at the claim resolution with cross-validation, adaptive references
    for t in plan(StudyConfig()):
        if t.kind == "claim":
            assert t.params["res"] >= 128 and t.params["folds"] == 4 and t.params["target"] == 0.02
    only = cases(replace(StudyConfig(), materials=("ketchup",)))
    assert only == {(s, "ketchup") for s in OBJECT_SCENES} | {("fog_volume", "")}
    one = replace(StudyConfig(), only_cases=("skin_sphere/skin1",))
    assert cases(one) == {("skin_sphere", "skin1")}
    assert {t.params["scene"] for t in plan(one) if t.kind == "cost"} == {"skin_sphere"}
    assert "--case skin_sphere/skin1" in one.command("experiments", ["claim"])
    # the fit-view rows: every measured view up to the claim view, the study's own among them
    sens = [t.params for t in plan(StudyConfig()) if t.kind == "sensitivity"]
    assert sens and all(p["fit_res_list"] == [16, 32, 64, 128] and p["families"] == ["wrap", "depthmap", "lut"]
                        for p in sens)
    assert {tuple(t.params["fit_res_list"]) for t in plan(StudyConfig.medium_config())
            if t.kind == "sensitivity"} == {(16, 32, 64)}
    lut = replace(StudyConfig.medium_config(), scenes=("torus", "ear_slab"), families=("lambert", "lut"))
    assert lut.command("x").startswith("difftrans study --medium --out x")
    assert "--scene torus --scene ear_slab --family lambert --family lut" in lut.command("x")
    from difftrans.study.runner import _check_config

    for bad, field in ((replace(QUICK, only_cases=("nowhere/skin1",)), "only_cases"),
                       (replace(QUICK, families=("nope",)), "families"),
                       (replace(QUICK, fit_res=3), "fit_res"),
                       (replace(QUICK, sensitivity_families=("lut", "nope")), "sensitivity_families"),
                       (replace(QUICK, dielectric_materials=("jelly",)), "dielectric_materials")):
        with pytest.raises(ValueError, match=f"^{field}:"):
            _check_config(bad, None)


def test_default_sweep_runs_every_scene_first_and_trims_families_off_the_sphere():
    """The full sweep's execution order is round-robin over the scenes (an interrupted sweep has
    covered every scene), the cost and failure-mode tasks follow the first round, and the shapes
    off the sphere fit ``shape_families`` (an explicit --family list is intersected with it)."""
    cfg = StudyConfig()
    tasks = plan(cfg)
    claims = [t for t in tasks if t.kind == "claim"]
    scenes = list(dict.fromkeys(s for s, _ in cfg.cases()))
    assert [t.params["scene"] for t in claims[:len(scenes)]] == scenes
    first_other = next(i for i, t in enumerate(tasks) if t.kind != "claim")
    assert first_other == len(scenes) + 1 and tasks[-1].kind == "claim"
    assert sorted((t.params["scene"], t.params["material"]) for t in claims) == sorted(cfg.cases())
    for t in claims:
        fams = t.params["families"]
        if t.params["scene"] in ("skin_sphere", "marble_dielectric", "fog_volume"):
            assert fams is None
        else:
            assert fams == list(cfg.shape_families) and "ssss" not in fams and "lambert" in fams
    narrow = plan(replace(cfg, families=("lambert", "ssss", "lut")))
    got = {t.params["scene"]: t.params["families"] for t in narrow if t.kind == "claim"}
    assert got["torus"] == ["lambert", "lut"] and got["skin_sphere"] == ["lambert", "ssss", "lut"]
    every = replace(cfg, shape_families=None)
    assert all(t.params["families"] is None for t in plan(every) if t.kind == "claim")
    assert "--every-family" in every.command("x") and "--every-family" not in cfg.command("x")


def test_report_only_writes_results_of_a_partial_sweep(quick_run, tmp_path):
    """A folder holding a few finished tasks: --report-only computes nothing and RESULTS.md says
    how many tasks are finished, which claim cases are missing and what the rest costs (by the
    finished tasks of each kind; kinds with none finished are counted apart)."""
    from difftrans.cli import main

    tasks = plan(QUICK)
    out = tmp_path / "partial"
    keep = _seeded_sweep(quick_run, out, lambda t: t.kind in ("thickness", "rr_bias")
                         or (t.kind == "claim" and t.params["scene"] == "fog_volume"))
    main(["study", "--quick", "--out", str(out), "--report-only"])
    assert sorted(os.listdir(out / "tasks")) == sorted(f"{t.key}.json" for t in keep)
    md = (out / "RESULTS.md").read_text()
    assert f"**This sweep is not finished**: {len(keep)} of its {len(tasks)} tasks are" in md
    assert "claim 1/2" in md and "Claim cases still to run: skin_sphere/skin1." in md
    assert "| fog_volume/fog | fog" in md  # the finished case is in the claim table
    assert "remaining tasks cost about" in md and "kinds with no finished task yet" in md
    full = (open(os.path.join(quick_run, "RESULTS.md")).read())
    assert "not finished" not in full


def test_moonshot_input_ceiling_bounds_only_when_not_measurably_below_the_best_trick():
    tricks = pd.DataFrame({"model": ["a", "b"], "look": [0.5, 0.7], "look_lo": [0.45, 0.66],
                           "de": [2.0, 1.0], "auto_rank": [0, 1]})
    cost = {("s", "a"): {"jax_ms": 1.0}, ("s", "b"): {"jax_ms": 5.0}}

    def allows(look, lo, hi):
        return R.moonshot(tricks, cost, "s", {"look": look, "look_lo": lo, "look_hi": hi})["allows"]

    assert allows(0.85, 0.80, 0.92) is True    # its interval reaches 0.9
    assert allows(0.69, 0.66, 0.72) is False   # below 0.9, not measurably below the best (0.70)
    assert allows(0.60, 0.55, 0.65) is None    # measurably below the best trick: bounds nothing
    assert R.moonshot(tricks, cost, "s", {})["allows"] is None
    m = R.moonshot(tricks, cost, "s", {"look": 0.7, "look_lo": 0.6, "look_hi": 0.8})
    assert m["model"] == "b" and not m["reached"] and abs(m["short"] - 0.2) < 1e-9


def test_a_crashing_worker_fails_only_its_own_task(tmp_path):
    """A task that kills its worker process (as the segfault that once stopped a whole sweep)
    breaks the pool; the other tasks rerun in a fresh pool and finish, a task that crashes once
    succeeds on its rerun, and the one that always crashes is isolated and reported as failed."""
    from tqdm import tqdm

    from difftrans.study.runner import CRASH_ROUNDS, Task, _execute
    from tests.study import crashy

    todo = ([Task("ok", {"i": i}) for i in range(3)] + [Task("crash", {}), Task("flaky", {})]
            + [Task("ok", {"i": i}) for i in range(3, 6)])
    with tqdm(total=len(todo), disable=True) as bar:
        results = list(_execute(todo, str(tmp_path), 2, None, bar, fn=crashy.run))
    by_key = {r["key"]: r for r in results}
    assert len(results) == len(todo) and set(by_key) == {t.key for t in todo}
    crash = Task("crash", {}).key
    assert "error" in by_key[crash] and "died" in by_key[crash]["error"]
    assert f"after {CRASH_ROUNDS} pool crashes" in by_key[crash]["error"]
    assert all("rows" in by_key[t.key] for t in todo if t.kind != "crash")


def test_cost_tasks_run_first_and_alone_even_with_a_scheduler():
    """The cost table times this machine: its tasks run before the pool starts, one at a time,
    never on a Dask cluster; every other task keeps the pool (or the scheduler) and plan order."""
    from difftrans.study.runner import _phases

    todo = plan(StudyConfig())
    phases = _phases(todo, 2, "tcp://example:8786")
    (alone, n_alone, sched_alone), (rest, n_rest, sched_rest) = phases
    assert {t.kind for t in alone} == {"cost"} and n_alone == 1 and sched_alone is None
    assert "cost" not in {t.kind for t in rest} and n_rest == 2 and sched_rest == "tcp://example:8786"
    assert [t.key for t in rest] == [t.key for t in todo if t.kind != "cost"]
    assert len(alone) + len(rest) == len(todo)
    assert _phases(todo, 0, None)[0][1] == 0  # in this process when the sweep runs in-process
    only_claims = [t for t in todo if t.kind == "claim"]
    assert _phases(only_claims, 2, None) == [(only_claims, 2, None)]  # no empty phase
