"""The table's default smoothness weights under the default (lab) loss, by nested cross-validation:
per outer fold of the skin sphere ring (benchmarks/scenes/skin_sphere_sun.toml, claim view 64²,
fit view 32², 4 folds), :func:`difftrans.fit.regularisation.choose_weights` over the fold's
training lights only (leave one out) on a wide grid of factors of (smooth_nl, smooth_vl) =
(0.003, 0.03); prints each fold's choice and validation losses, and the outer held-out look of
the table fitted with each grid point (reported, never used to choose).

    python benchmarks/lut_weights.py [--factors 0,1,10,100,1000,10000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fit_case import SCENE, case_configs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--factors", default="0,1,10,100,1000,10000")
    ap.add_argument("--nl", default=None, help="comma-separated smooth_nl per grid point (with --vl)")
    ap.add_argument("--vl", default=None, help="comma-separated smooth_vl per grid point (with --nl)")
    ap.add_argument("--loss", default="lab")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    from difftrans.fit.fitting import refine_references, rescore
    from difftrans.fit.regularisation import choose_weights
    from difftrans.render.registry import make_model
    from difftrans.study.cases import case_data, case_scene, fit_case_model

    factors = [float(x) for x in a.factors.split(",")]
    sc = case_scene(str(SCENE), "skin1", 64)
    passes = make_model("lut").passes | make_model("lambert").passes
    cfg, score_cfg = case_configs(steps=200, loss=a.loss)
    fd, sd = case_data(sc, passes, cfg, score_cfg, 32)
    base = make_model("lut", sd.prior)
    grid = [{"smooth_nl": f * 0.003, "smooth_vl": f * 0.03} for f in factors]
    if a.nl:
        grid = [{"smooth_nl": float(n), "smooth_vl": float(v)}
                for n, v in zip(a.nl.split(","), a.vl.split(","), strict=True)]
    out = {"factors": factors, "folds": []}
    for k, (train, _) in enumerate(fd.folds):
        ch = choose_weights(base, fd, cfg, lights=train, grid=grid, memo=fd.memo)
        out["folds"].append({"chosen": ch.weights, "losses": [r["loss"] for r in ch.rows]})
        print("fold", k + 1, ch.weights, [round(r["loss"], 3) for r in ch.rows], flush=True)
    lam = fit_case_model(make_model("lambert", sd.prior), fd, sd, cfg.baseline(), "lambert")
    fits = [fit_case_model(make_model("lut", sd.prior, **g), fd, sd, cfg, "lut") for g in grid]
    sd = refine_references(sd, fits, lam, score_cfg)
    lam = rescore(lam, sd.scorer)
    out["outer_look"] = []
    for g, f in zip(grid, fits, strict=True):
        look = sd.scorer.look(rescore(f, sd.scorer).scores, lam.scores).overall
        out["outer_look"].append([look.estimate, look.low, look.high])
        print(g, "outer look", round(look.estimate, 4), [round(look.low, 4), round(look.high, 4)], flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
