"""Held-out look against the fit view's resolution: the measurement behind the study's default
fit view (issue 24: the smallest fit view whose look is within 0.01 of every larger one).

    python benchmarks/fit_view.py [--material skin1 --material marble] [--res 128]
        [--fit-res 16 --fit-res 32 --fit-res 64 --fit-res 128] [--model lut ...]
        [--json benchmarks/fit_view.jsonl]

Scene: ``benchmarks/scenes/skin_sphere_sun.toml`` (a sphere under 8 directional ring lights plus
the study's light above) with each material, claim view ``res``² (the study's, 128² by default),
4 folds by light, the study's training truth (32 spp in two halves) rendered at each fit view,
and **one** score view per material for every fit view: adaptive two-half references (64–1024
spp, ±0.02) refined once for the best fit, so the looks of one material differ only by the fit
view. Every model is the study's first candidate of its family fitted with the library's
defaults (:class:`difftrans.fit.FitConfig`, ``--optimizer auto``, parents shared).

One JSON row per (material, model, fit view) is appended to ``--json``; the last line printed
is :func:`difftrans.study.report.smallest_fit_view` of the rows.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

from fit_case import SCENE, case_configs

#: the families fitted by default: the study's shape families without the baseline (the blurred
#: families are 16× dearer at a 128² fit view; name them with --model to include them)
DEFAULT_MODELS = ("wrap", "twosided", "filament", "depthmap", "preintegrated", "lut", "transmittance",
                  "localthickness")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--material", action="append", default=None)
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--fit-res", type=int, action="append", default=None)
    ap.add_argument("--model", action="append", default=None, help="a registry family (repeat)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()

    from difftrans.fit.fitting import refine_references, rescore
    from difftrans.fit.selection import build
    from difftrans.render.registry import baseline_model
    from difftrans.study.cases import case_data, case_scene, families, fit_case_model
    from difftrans.study.report import smallest_fit_view

    materials = a.material or ["skin1", "marble"]
    views = sorted(a.fit_res or [16, 32, 64, 128])
    if max(views) > a.res:
        ap.error(f"--fit-res: at most the claim view ({a.res})")
    names = tuple(a.model or DEFAULT_MODELS)
    cands = [f.candidates[0] for f in families("object", 1, only=names)]
    cfg, score_cfg = case_configs()
    rows = []
    for mat in materials:
        sc = case_scene(str(SCENE), mat, a.res)
        models = {c.label: build(c, sc) for c in cands}
        passes = baseline_model(sc.kind).passes.union(*(m.passes for m in models.values()))
        # one score view (and one reference) for every fit view; at the claim view itself the
        # fit trains on the score view's data with the training truth's spp, as a study case
        # does (study.claim: ``spp`` of the score config is the training spp when the views agree)
        _, sd = case_data(sc, passes, cfg, replace(score_cfg, spp=cfg.spp), a.res)
        fits = {}
        for view in views:
            fd = sd if view >= a.res else case_data(sc, passes, cfg, score_cfg, view)[0]
            lam = fit_case_model(baseline_model(sc.kind, sd.prior), fd, sd, cfg.baseline(), "lambert")
            for c in cands:
                t0 = time.perf_counter()
                f = fit_case_model(build(c, sc, sd.prior), fd, sd, cfg, f"{mat} {c.label} @{view}")
                fits[c.label, view] = (f, lam, time.perf_counter() - t0)
                print(mat, c.label, view, f"{time.perf_counter() - t0:.1f} s", flush=True)
        best = min((f for f, _, _ in fits.values()), key=lambda f: f.scores.sums["d_lab"].mean())
        sd = refine_references(sd, [best], next(iter(fits.values()))[1], score_cfg)
        for (label, view), (f, lam, secs) in fits.items():
            look = sd.scorer.look(rescore(f, sd.scorer).scores, rescore(lam, sd.scorer).scores).overall
            row = {"material": mat, "case": f"{SCENE.stem}/{mat}", "model": label, "fit_res": view,
                   "res": a.res, "look": look.estimate, "look_lo": look.low, "look_hi": look.high,
                   "seconds": secs, "fold_steps": [int(r.steps) for r in f.fold_results],
                   "reference_spp": [int(s) for s in sd.scorer.spp]}
            rows.append(row)
            print(json.dumps(row), flush=True)
            if a.json:
                with open(a.json, "a") as fh:
                    fh.write(json.dumps(row) + "\n")
    choice = smallest_fit_view(rows)
    print(json.dumps({"fit_res": choice["fit_res"], "largest": choice["largest"],
                      "per_case": {f"{k[0]} {k[1]}": v for k, v in choice["per_case"].items()}}))


if __name__ == "__main__":
    main()
