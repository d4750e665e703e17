"""The learned network's sensitivity to the step budget: one start (its own initial guess), folds
0 and 2 of the fit benchmark's case (skin sphere ring, fit view 32², 4 folds), L-BFGS-B capped at
300 and at 900 steps; the training and held-out fitting losses (log loss + weight decay, what the
fit minimises) of each.

    python benchmarks/learned_budget.py
"""

import time
from dataclasses import replace

from fit_case import SCENE, case_configs

from difftrans.fit.solve import loss_at, run_fit
from difftrans.render.registry import make_model
from difftrans.study.cases import case_data, case_scene

sc = case_scene(str(SCENE), None, 64)
m = make_model("learned")
passes = m.passes | make_model("lambert").passes
cfg, score_cfg = case_configs()
fd, sd = case_data(sc, passes, cfg, score_cfg, 32)
m = make_model("learned", sd.prior)
for f in (0, 2):
    train, held = fd.folds[f]
    p0 = m.init(sd.prior)
    for steps in (300, 900):
        t0 = time.perf_counter()
        res, p = run_fit(m, fd, replace(cfg, steps=steps), train, p0)
        print(f"fold {f} steps {steps}: status {res.status} iters {res.steps} train loss {loss_at(m, fd, cfg, train, p):.6f} "
              f"held-out loss {loss_at(m, fd, cfg, held, p):.6f} ({time.perf_counter()-t0:.0f} s)", flush=True)
