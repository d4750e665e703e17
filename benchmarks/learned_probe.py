"""Variants of the learned network, each fitted once per fold from its own start only (no parent
start, no inner validation: about 1/8 of a library fit's work), scored held out on the fit
benchmark's case — a quick way to compare options, not the library's fit.

    python benchmarks/learned_probe.py --variant NAME:OPTIMIZER:LR:STEPS[:key=val,key=val] ...
                                       [--directions 8] [--json out.jsonl]

``key=val``: a learned option (``width=32``, ``relative=log``), or ``cfg.FIELD=val`` for a
FitConfig field (``cfg.loss=lab``). Scene and settings as ``fit_case.py`` (skin sphere ring,
claim view 64², fit view 32², 4 folds); ``--directions`` training-only directional lights
(16 spp). The references are refined once for the ``lut`` fit (the comparison row, fitted with
the library's defaults). Per variant: the cross-validated look with its interval, per light and
per light group, each fold's steps, status, training loss and seconds, and the mean look of fold
0's parameters on its own training lights (in-sample, to tell under-fitting from over-fitting).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from fit_case import SCENE, case_configs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--variant", action="append", required=True,
                    help="NAME:OPTIMIZER:LR:STEPS[:key=val,...] (repeat)")
    ap.add_argument("--directions", type=int, default=8)
    ap.add_argument("--fit-res", type=int, default=32)
    ap.add_argument("--scene", default=str(SCENE))
    ap.add_argument("--json", default=None, help="append one JSON line per variant")
    a = ap.parse_args()

    from difftrans.fit.fitting import refine_references, render_named, rescore
    from difftrans.fit.solve import run_fit
    from difftrans.render.registry import make_model, option_strings, parse_model_options
    from difftrans.study.cases import case_data, case_scene, fit_case_model, heldout_images

    sc = case_scene(a.scene, None, 64)
    passes = frozenset().union(*(make_model(n).passes for n in ("learned", "lut", "lambert")))
    cfg, score_cfg = case_configs()
    cfg = replace(cfg, train_directions=a.directions, train_directions_spp=16)
    fd, sd = case_data(sc, passes, cfg, score_cfg, a.fit_res)
    lam = fit_case_model(make_model("lambert", sd.prior), fd, sd, cfg.baseline(), "lambert")
    lut = fit_case_model(make_model("lut", sd.prior), fd, sd, cfg, "lut")
    sd = refine_references(sd, [lut], lam, score_cfg)
    lam = rescore(lam, sd.scorer)

    def looks(imgs):
        x = sd.scorer.look(sd.scorer.score(imgs), lam.scores)
        return x, {"lights": {n: round(i.estimate, 3) for n, i in zip(sd.scorer.lights, x.per_light, strict=True)},
                   "groups": {g: round(i.estimate, 3) for g, i in x.per_group.items()}}

    def emit(row):
        print(json.dumps(row), flush=True)
        if a.json:
            with Path(a.json).open("a") as fh:
                fh.write(json.dumps(row) + "\n")

    x, per = looks(lut.heldout_images)
    emit({"variant": "lut (library fit)", "directions": a.directions, "look": x.overall.estimate,
          "lo": x.overall.low, "hi": x.overall.high, **per})
    for v in a.variant:
        name, opt, lr, steps, *kv = v.split(":")
        given = option_strings(kv[0].split(",") if kv and kv[0] else [])
        fit_fields = {k[4:]: given.pop(k) for k in list(given) if k.startswith("cfg.")}
        model = make_model("learned", sd.prior, **parse_model_options("learned", given))
        c = replace(cfg, optimizer=opt, lr=float(lr), steps=int(steps), **fit_fields)
        ps, folds = [], []
        t0 = time.perf_counter()
        for f, (train, _) in enumerate(fd.folds):
            t1 = time.perf_counter()
            res, p = run_fit(model, fd, c, train, model.init(fd.prior), desc=f"{name} fold {f}")
            ps.append(p)
            folds.append({"steps": int(res.steps), "status": res.status, "loss": float(res.best_loss),
                          "start_loss": float(res.start_loss), "s": time.perf_counter() - t1})
        x, per = looks(heldout_images(model, ps, fd.folds, sd))
        _, own = looks(np.asarray(render_named(model, ps[0], sd.inputs, tuple(sd.scorer.lights))))
        held0 = set(fd.folds[0][1])
        emit({"variant": v, "directions": a.directions, "look": x.overall.estimate, "lo": x.overall.low,
              "hi": x.overall.high, "s": time.perf_counter() - t0, "folds": folds, **per,
              "fold0_in_sample_look": float(np.mean([val for n, val in own["lights"].items()
                                                     if n not in held0]))})


if __name__ == "__main__":
    main()
