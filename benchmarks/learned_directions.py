"""The learned network's held-out look against the number of training-only light directions
(issue 25's curve), beside the families it is compared with, on the fit benchmark's case.

    python benchmarks/learned_directions.py [--directions 0 8 32] [--model learned --model lut]
                                            [--scene FILE] [--material PRESET] [--json out.json]

Scene and settings as ``benchmarks/fit_convergence.py`` (skin sphere under a ring of 8
directional lights plus the light above, 4 folds by light, claim view 64², fit view 32², training
truth 32 spp, adaptive two-half references 64–1024 spp refined for the best fit); each fold
additionally trains on N directional lights spread over the sphere
(:func:`difftrans.fit.fitting.training_directions`, ``--directions-spp`` samples per pixel),
which are never held out or scored. Every fit uses the library's defaults. The references are refined once, for the
first fit (adaptive, to ±0.02 on its look), and every later fit is scored on the same ones.
Reports per (model, N), as each fit ends: the cross-validated look with its interval, the data
seconds (training truth of the directions and passes), the fit wall time per fold (one call:
includes compilation and the parents' fits) and each fold's steps and stopping status.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

from fit_case import SCENE, case_configs


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--directions", type=int, nargs="+", default=[0, 8, 32])
    ap.add_argument("--directions-spp", type=int, default=16)
    ap.add_argument("--model", action="append", default=None, help="repeat; default learned and lut")
    ap.add_argument("--option", action="append", default=[], help="learned option key=value (repeat)")
    ap.add_argument("--scene", default=str(SCENE),
                    help="scene file (default: the skin sphere ring; benchmarks/scenes/blob_jade.toml "
                         "is the custom-medium mesh case)")
    ap.add_argument("--material", default=None, help="replace the scene's material by this preset")
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--fit-res", type=int, default=32)
    ap.add_argument("--steps", type=int, default=None, help="the fits' step cap (default: the library's)")
    ap.add_argument("--optimizer", default=None, help="the fits' optimiser (default: the library's)")
    ap.add_argument("--lr", type=float, default=None, help="Adam's learning rate (default: the library's)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()

    import difftrans
    from difftrans.fit.fitting import refine_references, rescore
    from difftrans.render.registry import make_model, option_strings, parse_model_options
    from difftrans.study.cases import case_data, case_scene, fit_case_model

    names = a.model or ["learned", "lut"]
    given = option_strings(a.option)
    opts = {"learned": parse_model_options("learned", given)} if given else {}
    sc = case_scene(a.scene, a.material, a.res)
    passes = frozenset().union(*(make_model(n).passes for n in names + ["lambert"]))
    fit = {k: v for k, v in (("steps", a.steps), ("optimizer", a.optimizer), ("lr", a.lr)) if v}
    cfg, score_cfg = case_configs(**fit)
    out = {"difftrans": str(Path(difftrans.__file__).parent), "scene": a.scene,
           "material": sc.material.name,
           "directions_spp": a.directions_spp, "steps": cfg.steps,
           "optimizer": cfg.optimizer, "lr": cfg.lr, "options": {k: v for k, v in opts.items()}, "runs": []}
    lam, sd, refined = None, None, False
    for n in a.directions:
        c = replace(cfg, train_directions=n, train_directions_spp=a.directions_spp)
        t0 = time.perf_counter()
        fd, sd_n = case_data(sc, passes, c, score_cfg, a.fit_res)
        truth_s = time.perf_counter() - t0
        sd = sd_n if sd is None else sd
        if lam is None:
            lam = fit_case_model(make_model("lambert", sd.prior), fd, sd, c.baseline(), "lambert")
        for name in names:
            t0 = time.perf_counter()
            f = fit_case_model(make_model(name, sd.prior, **opts.get(name, {})), fd, sd, c, name)
            sec = (time.perf_counter() - t0) / len(fd.folds)
            if not refined:  # the references refined once, for the first fit; later fits are
                sd = refine_references(sd, [f], lam, score_cfg)  # scored on the same references
                lam, refined = rescore(lam, sd.scorer), True
            look = sd.scorer.look(rescore(f, sd.scorer).scores, lam.scores).overall
            out["runs"].append({"model": name, "directions": n, "fit_s_per_fold": sec,
                                "data_s": truth_s, "look": look.estimate, "look_lo": look.low,
                                "look_hi": look.high,
                                "fold_steps": [int(r.steps) for r in f.fold_results],
                                "fold_status": [r.status for r in f.fold_results]})
            print(out["runs"][-1], flush=True)
            if a.json:  # written after every fit: a run cut short keeps what it measured
                Path(a.json).write_text(json.dumps(out, indent=1))
    out["reference_spp"] = [int(s) for s in sd.scorer.spp]
    print(json.dumps(out, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
