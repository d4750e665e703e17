"""The default fit of a family on the study's case set-up, at a step budget and at three times it:
held-out look and wall time per fold (issue 24's acceptance check).

    python benchmarks/fit_convergence.py [--model lut] [--steps 200] [--repeats 3] [--json out.json]

Scene: ``benchmarks/scenes/skin_sphere_sun.toml`` (skin1 sphere, 8 directional lights plus the
study's light above), claim view 64², fit view 32², 4 folds, training truth 32 spp, adaptive
two-half references (64–1024 spp, ±0.02 per light) refined for the model's fit — the study's
claim settings (:func:`difftrans.study.claim.claim`) at a 64² claim view. The fit's settings are
the library's defaults (:class:`difftrans.fit.FitConfig`) with ``steps`` as given, so the same
script measures the code before and after a change of the defaults (run it from a checkout of
each, e.g. ``git worktree add /tmp/before <commit>`` and ``PYTHONPATH=/tmp/before``).

Wall times are whole calls of :func:`difftrans.study.cases.fit_case_model` (every fold, the
held-out renders at the claim view and their scoring, and — from issue 24 on — the fits of the
model's parents that its nested start needs, never reused between calls), divided by the folds;
the first call includes compilation, the others are the median of ``repeats`` warm calls.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path

from fit_case import SCENE, case_configs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", action="append", default=None,
                    help="a registry model (repeat the flag; default lut; 'all': every object model)")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--fit-res", type=int, default=32)
    ap.add_argument("--material", default="skin1")
    ap.add_argument("--parents", choices=("alone", "shared"), default="alone",
                    help="alone: every timed fit refits its parents; shared: the parents' fits are "
                         "kept between calls (as in a study case, where they are candidates too)")
    ap.add_argument("--optimizer", default=None, help="override the default optimiser")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()

    import difftrans
    from difftrans.fit.fitting import refine_references, rescore
    from difftrans.render.registry import MODELS, make_model
    from difftrans.study.cases import case_data, case_scene, fit_case_model

    names = a.model or ["lut"]
    if names == ["all"]:
        names = [m.name for m in MODELS.values() if m.scene_kind == "object"]
    sc = case_scene(str(SCENE), a.material, a.res)
    passes = frozenset().union(*(make_model(n).passes for n in names + ["lambert"]))
    cfg, score_cfg = case_configs(steps=a.steps, **({"optimizer": a.optimizer} if a.optimizer else {}))
    fd, sd = case_data(sc, passes, cfg, score_cfg, a.fit_res)
    lam = fit_case_model(make_model("lambert", sd.prior), fd, sd, cfg.baseline(), "lambert")
    out = {"difftrans": str(Path(difftrans.__file__).parent), "optimizer": cfg.optimizer,
           "parents": a.parents,
           "loss": cfg.loss, "folds": len(fd.folds), "models": {}}
    fits = {}
    for name in names:
        rec = out["models"][name] = {}
        for steps in (a.steps, 3 * a.steps):
            c = replace(cfg, steps=steps)
            times = []
            for _ in range(a.repeats if steps == a.steps else 1):
                # alone: every timed fit starts with an empty memo, so its time includes its
                # parents' fits (the nested starts); shared: only the model's own entries (its
                # fits, its image Jacobian) are dropped (no-op before issue 24: no memo)
                memo = getattr(fd, "memo", {})
                mkey = make_model(name, sd.prior).key
                for k in list(memo):
                    if a.parents == "alone" or (isinstance(k, tuple) and mkey in k):
                        del memo[k]
                t0 = time.perf_counter()
                f = fit_case_model(make_model(name, sd.prior), fd, sd, c, name)
                times.append((time.perf_counter() - t0) / len(fd.folds))
            fits[name, steps] = f
            rec[steps] = {"cold_s_per_fold": times[0],
                          "warm_s_per_fold": statistics.median(times[1:]) if len(times) > 1 else None,
                          "fold_steps": [int(r.steps) for r in f.fold_results],
                          "fold_status": [r.status for r in f.fold_results]}
            print(name, steps, rec[steps], flush=True)
    best = min((f for (n, s), f in fits.items() if s == a.steps),
               key=lambda f: f.scores.sums["d_lab"].mean())
    sd = refine_references(sd, [best], lam, score_cfg)
    lam = rescore(lam, sd.scorer)
    for (name, steps), f in fits.items():
        look = sd.scorer.look(rescore(f, sd.scorer).scores, lam.scores).overall
        out["models"][name][steps].update(look=look.estimate, look_lo=look.low, look_hi=look.high)
    out["reference_spp"] = [int(s) for s in sd.scorer.spp]
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
