"""Wall time of each family's default fit per fold on the fit benchmark's case, and the fit it
reaches (per-fold training loss, held-out look): the check that a change to the optimiser's
arithmetic makes a fit faster without moving its answer.

    python benchmarks/fit_time.py --model combined --model ssss [--repeats 2] [--json out.json]

Case: ``fit_case.SCENE`` (the skin1 sphere under 8 ring lights plus one above), claim view 64²,
fit view 32², 4 folds, training truth 32 spp (:mod:`fit_case`). Lambert is fitted once first;
each family's parents are kept between calls (as in a study case, where they are candidates
too), its own fits and Jacobians dropped before every call. Time = one whole
:func:`difftrans.study.cases.fit_case_model` call ÷ folds: the first call (compilation included)
and the warm ones after it. The look is scored against the case's first-pass references (not
refined for the fit), so compare it between runs of this script, not with fit_convergence's.
Run it from a checkout of each commit (``PYTHONPATH=<worktree>``) to compare two versions.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from fit_case import SCENE, case_configs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", action="append", required=True, help="a registry model (repeat the flag)")
    ap.add_argument("--repeats", type=int, default=2, help="calls per family, the first one cold")
    ap.add_argument("--material", default="skin1")
    ap.add_argument("--json", default=None, help="append one JSON line per family to this file")
    a = ap.parse_args()

    import difftrans
    from difftrans.render.registry import make_model
    from difftrans.study.cases import case_data, case_scene, fit_case_model

    sc = case_scene(str(SCENE), a.material, 64)
    passes = frozenset().union(*(make_model(n).passes for n in a.model + ["lambert"]))
    cfg, score_cfg = case_configs(steps=200)
    fd, sd = case_data(sc, passes, cfg, score_cfg, 32)
    lam = fit_case_model(make_model("lambert", sd.prior), fd, sd, cfg.baseline(), "lambert")
    for name in a.model:
        mkey = make_model(name, sd.prior).key
        times = []
        for _ in range(max(1, a.repeats)):
            for k in list(fd.memo):
                if isinstance(k, tuple) and mkey in k:
                    del fd.memo[k]
            t0 = time.perf_counter()
            f = fit_case_model(make_model(name, sd.prior), fd, sd, cfg, name)
            times.append((time.perf_counter() - t0) / len(fd.folds))
        look = sd.scorer.look(f.scores, lam.scores).overall
        row = {"model": name, "difftrans": str(Path(difftrans.__file__).parent),
               "cold_s_per_fold": times[0], "warm_s_per_fold": times[1:],
               "fold_iterations": [int(r.steps) for r in f.fold_results],
               "fold_loss": [float(r.losses[r.best_step]) for r in f.fold_results],
               "look": look.estimate, "look_lo": look.low, "look_hi": look.high}
        print(json.dumps(row), flush=True)
        if a.json:
            with open(a.json, "a") as fh:
                fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
