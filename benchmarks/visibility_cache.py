"""The per-light screen visibility cache (``Term.shadow_bias``, ``Model.with_light_cache``):
whole fits with and without it, interleaved so that a loaded machine slows both alike.

    python benchmarks/visibility_cache.py [--model wrap --model depthmap ...] [--repeats 3]

Case: ``fit_case.SCENE`` (skin1 sphere, 8 ring lights plus one above), claim view 64², fit view
32², 4 folds, the library's default fit (``auto``). "Without" builds the same model with every
term's ``shadow_bias`` cleared, so its terms compute the shadow-map visibility at every
evaluation as before the cache. Per model: median seconds per fold of ``repeats`` warm
``fit_case_model`` calls each way (parents kept between calls, the model's own entries dropped),
and the largest difference of the fold losses (the cache changes no value).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time

from fit_case import SCENE, case_configs


def without_cache(model):
    """The same model whose terms declare no screen visibility (each computes its own)."""
    return dataclasses.replace(model, terms=tuple(dataclasses.replace(t, shadow_bias=None) for t in model.terms))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", action="append", default=None)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()

    from difftrans.render.registry import make_model
    from difftrans.study.cases import case_data, case_scene, fit_case_model

    names = a.model or ["wrap", "twosided", "depthmap", "preintegrated", "tsd"]
    sc = case_scene(str(SCENE), "skin1", 64)
    passes = frozenset().union(*(make_model(n).passes for n in names + ["lambert"]))
    cfg, score_cfg = case_configs()
    fd, sd = case_data(sc, passes, cfg, score_cfg, 32)
    out = {}
    for name in names:
        with_ = make_model(name, sd.prior)
        variants = {"cached": with_, "uncached": without_cache(with_)}
        times = {k: [] for k in variants}
        losses = {}
        for rep in range(a.repeats + 1):  # the first round compiles
            for label, m in variants.items():
                for k in [k for k in fd.memo if isinstance(k, tuple) and m.key in k]:
                    del fd.memo[k]
                t0 = time.perf_counter()
                f = fit_case_model(m, fd, sd, cfg, f"{name} {label}")
                if rep:
                    times[label].append((time.perf_counter() - t0) / len(fd.folds))
                losses[label] = [float(r.best_loss) for r in f.fold_results]
        row = {k: statistics.median(v) for k, v in times.items()}
        row["speedup"] = row["uncached"] / row["cached"]
        row["max_loss_difference"] = max(abs(x - y) / max(abs(y), 1e-30)
                                         for x, y in zip(losses["cached"], losses["uncached"], strict=True))
        out[name] = row
        print(name, json.dumps(row), flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
