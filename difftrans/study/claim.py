"""The claim experiment: one case (scene × material), every light held out once.

For the case (:mod:`difftrans.study.cases`): the training ground truth is rendered on the fit
view, the scoring references on the score view (two independent halves per light, extended
until the look score's interval is ±``target`` per light, or stops shrinking, or the cap). Then:

1. **Candidates.** The best-fit Lambert baseline (a fog's: the bare backdrop) and every family's
   candidates, fitted on the folds (cross-validation by light: every light scored by the fold
   that held it out) and scored against the final references: debiased look with its 90 %
   interval over tiles × lights, per direction class, the debiased error, plain ΔE00, JND share,
   FLIP, and the ceiling (the look a perfect model gets against this reference).
2. **auto**: the paired selection over the candidates (:meth:`Scorer.select`): the cheapest whose
   paired upper bound on E − E_best is under the margin.
3. **Oracle** (capacity vs generalisation): each family's best cross-validated candidate fitted on
   each scored light by itself and scored there (:func:`~difftrans.study.cases.oracle_fit`).
4. **Input ceiling** (:mod:`difftrans.study.ceiling`): the per-pixel regressor over the union of
   the passes and the images of the ``stack`` best cross-validated tricks (per fold, with that
   fold's parameters), on the same folds and scorer.
5. **Mitsuba's spp sweep**: the path tracer's own images at a few spp (prefixes of the training
   stream, independent of the references) scored the same way, with its measured time per
   sample (from the reference stream's render seconds), so a trick's error has an equal-error spp.
6. **Cost**: ground-truth seconds (cumulative render seconds of the streams, cached or not) and
   fit seconds.

Rows (JSON-able): ``experiment`` = ``claim`` (one per candidate, plus ``auto``), ``oracle`` (one per
family), ``input_ceiling``, ``mitsuba`` (one per spp) and ``case`` (the case's costs and
references). Looks are unitless; errors debiased RMS ΔE*ab unless ``de00`` (plain CIEDE2000);
times in seconds (``*_seconds``) or ms (``*_ms``) on the machine that ran the task.
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["claim", "score_row"]


def _iv(prefix: str, iv) -> dict:
    return {prefix: float(iv.estimate), f"{prefix}_lo": float(iv.low), f"{prefix}_hi": float(iv.high)}


def _mean_error(fit) -> float:
    """The mean of a fit's per-light ``d_lab`` score sums (lower is better): how the case ranks its fits."""
    return float(fit.scores.sums["d_lab"].mean())


def _train_loss(fit) -> float:
    """The mean over folds of the chosen fits' training losses (what the fitter minimised)."""
    return float(np.mean([r.best_loss for r in fit.fold_results]))


def loss_ranking(fits: dict) -> dict:
    """How well the training loss ranks a case's fits against their held-out error: Spearman's ρ
    over the fits (1: the same order) and the number of fits; NaN with fewer than 3."""
    from scipy.stats import spearmanr

    tl = [_train_loss(f) for f in fits.values()]
    he = [_mean_error(f) for f in fits.values()]
    rho = float(spearmanr(tl, he).statistic) if len(tl) >= 3 else float("nan")
    return {"loss_rank_spearman": rho, "loss_rank_fits": len(tl)}


def _stacked(model, fold_params, fd, sd, name: str):
    """The trick ``model`` as a stacked basis of the input ceiling: fold ``i``'s parameters
    (fitted on that fold's training lights) rendered for every light of the fit or score view."""
    from ..fit.fitting import render_named
    from .ceiling import Stacked

    def render(i: int, view: str):
        d = fd if view == "fit" else sd
        return render_named(model, fold_params[i], d.inputs, d.inputs.light_names)

    return Stacked(name, render)


def score_row(scorer, scores, lambert) -> dict:
    """The scores of one model's images against the case's references (see the module)."""
    from ..fit.scoring import DIRECTIONS

    look = scorer.look(scores, lambert)
    err = scorer.error(scores)
    row = {**_iv("look", look.overall), **_iv("de", err.overall)}
    for d in DIRECTIONS:
        if d in look.per_group:
            row.update(_iv(f"look_{d}", look.per_group[d]))
        else:
            row.update({f"look_{d}": float("nan"), f"look_{d}_lo": float("nan"),
                        f"look_{d}_hi": float("nan")})
    row.update(_iv("look_scielab", scorer.look(scores, lambert, "d_scielab").overall))
    m = scores.plain_mean
    row.update(de00=m["delta_e00_mean"], jnd_share=m["jnd_share"], flip=m["flip_mean"])
    return row


def _stream_seconds(sc, lights, spp, seed: int) -> np.ndarray:
    """[L] cumulative Mitsuba render seconds of each light's stream at ``spp`` (cache reads)."""
    from ..truth import render_light

    return np.asarray([render_light(sc, sc.light(n), int(s), seed)[1]["seconds"]
                       for n, s in zip(lights, spp, strict=True)], float)


def _mitsuba_rows(sc, sd, lam, spps, ns_per_sample: float, res_ms: int) -> list[dict]:
    """Mitsuba's own images at each spp (the training stream, seed ``TRUTH_SEED``) scored like a
    trick, with the time per frame at ``res_ms``² from the measured ns per sample."""
    from .. import defaults
    from ..truth import render_truth

    film = np.where(sd.film > 0, sd.film, 1.0)[None, ..., None]
    rows = []
    for s in spps:
        imgs = render_truth(sc, sd.scorer.lights, spp=int(s), seed=defaults.TRUTH_SEED,
                            desc=f"mitsuba {s} spp").images
        sc_row = score_row(sd.scorer, sd.scorer.score(imgs / film), lam)
        rows.append({"experiment": "mitsuba", "model": f"mitsuba {s} spp", "spp": int(s),
                     "ms_frame": ns_per_sample * res_ms * res_ms * s * 1e-6, "cost_res": res_ms, **sc_row})
    return rows


def claim(p: dict) -> list[dict]:
    """One case: see the module docstring. ``p``: scene, material, res, fit_res, spp, score_spp,
    min_score_spp, target, steps, shadow_res, uv_res, folds, per_family, oracle, ceiling,
    mitsuba_spp, regressor (dict of :class:`~difftrans.study.ceiling.RegressorConfig`), margin."""
    from dataclasses import replace

    from .. import defaults
    from ..fit import FitConfig
    from ..fit.fitting import refine_references, rescore
    from ..fit.report import clear_baseline
    from ..fit.selection import build
    from ..passes import PassOptions
    from ..render.registry import baseline_model, scene_kind
    from . import ceiling as C
    from .cases import case_data, case_scene, families, fit_case_model, oracle_fit

    t_task = time.perf_counter()
    sc = case_scene(p["scene"], p.get("material", ""), p["res"])
    fams = families(sc.kind, p.get("per_family"), p.get("families"))
    cands = [c for f in fams for c in f.candidates]
    family_of = {c.label: f.name for f in fams for c in f.candidates}
    sk = scene_kind(sc.kind)
    obj = sk.fitted  # the baseline is a fit (an object); a fog's is its clear backdrop
    models = {c.label: build(c, sc) for c in cands}
    passes = frozenset().union(*(m.passes for m in models.values()))
    if obj:
        passes |= baseline_model(sk.name).passes
        if p.get("ceiling", True):
            passes |= C.CEILING_PASSES
    elif p.get("ceiling", True):
        passes |= {"view_thickness", "backdrop"}
    popts = PassOptions(shadow_resolution=p["shadow_res"], uv_resolution=p["uv_res"])
    same = p["fit_res"] == p["res"]
    cfg = FitConfig(spp=p["spp"], score_spp=2, adaptive=False, folds=p["folds"], steps=p["steps"],
                    passes=popts, pass_spp=16, margin=p.get("margin", defaults.MARGIN))
    score_cfg = replace(cfg, spp=p["spp"] if same else 1, score_spp=p["score_spp"], adaptive=True,
                        min_score_spp=p["min_score_spp"], target=p["target"], pass_spp=None)
    fd, sd = case_data(sc, passes, cfg, score_cfg, p["fit_res"])

    # 1. the baseline and the candidates (folds), then the adaptive references, rescored
    t0 = time.perf_counter()
    if obj:
        lam = fit_case_model(baseline_model(sk.name, sd.prior), fd, sd, cfg.baseline(), sk.label)
    else:
        lam = clear_baseline(sd)
    fits, failed = {}, {}
    is_base = {c.label for c in cands if obj and c.model == sk.baseline and not c.options}
    for c in cands:
        try:
            fits[c.label] = lam if c.label in is_base else fit_case_model(
                build(c, sc, sd.prior), fd, sd, cfg, c.label)
        except Exception as exc:  # one model that cannot be fitted must not lose the case
            failed[c.label] = f"{type(exc).__name__}: {exc}"[:300]
    cands = [c for c in cands if c.label in fits]
    fit_seconds = time.perf_counter() - t0
    t0 = time.perf_counter()
    best = min(fits.values(), key=_mean_error)
    sd = refine_references(sd, [best], lam, score_cfg)
    refine_seconds = time.perf_counter() - t0
    fits = {k: rescore(f, sd.scorer) for k, f in fits.items()}
    lam = rescore(lam, sd.scorer)
    scorer = sd.scorer
    ceil = scorer.ceilings(lam.scores)["debiased"]
    base = {"scene": p["scene"], "material": sc.material.name, "kind": sc.kind,
            "case": f"{p['scene']}/{sc.material.name}", "boundary": sc.boundary.type,
            "res": f"{sc.resolution[0]}x{sc.resolution[1]}", "fit_res": p["fit_res"],
            "n_lights": len(scorer.lights), "folds": len(fd.folds), "ceiling": ceil["value"],
            "ceiling_below_0.9": bool(ceil["below_0.9"])}

    # 2. auto: the paired selection (the candidates in their cheapest-first order)
    sel = scorer.select([fits[c.label].scores for c in cands], cfg.margin)
    chosen = cands[sel.choice].label
    rows = []
    lam_row = score_row(scorer, lam.scores, lam.scores)
    baseline_label = sk.label
    if not any(c.label == baseline_label for c in cands):
        rows.append({**base, "experiment": "claim", "model": baseline_label, "family": "baseline",
                     "model_name": lam.model.name, "role": "baseline", "n_params": lam.n_params,
                     "forward_ms": lam.forward_ms, "fit_seconds": lam.fit_seconds, **lam_row})
    for i, c in enumerate(cands):
        f = fits[c.label]
        rows.append({**base, "experiment": "claim", "model": c.label, "family": family_of[c.label],
                     "model_name": c.model, "role": "baseline" if c.label in is_base else "candidate",
                     "n_params": f.n_params, "forward_ms": f.forward_ms, "fit_seconds": f.fit_seconds,
                     "auto_rank": i, **score_row(scorer, f.scores, lam.scores),
                     "diff_to_best": float(sel.diffs[i].estimate), "diff_to_best_hi": float(sel.diffs[i].high),
                     "chosen": c.label == chosen})
    cf = fits[chosen]
    rows.append({**base, "experiment": "claim", "model": "auto", "family": family_of[chosen],
                 "model_name": cands[sel.choice].model, "role": "auto", "auto_choice": chosen,
                 "n_params": cf.n_params, "forward_ms": cf.forward_ms, "fit_seconds": cf.fit_seconds,
                 **score_row(scorer, cf.scores, lam.scores), "margin": cfg.margin,
                 "diff_to_best": float(sel.diffs[sel.choice].estimate),
                 "diff_to_best_lo": float(sel.diffs[sel.choice].low),
                 "diff_to_best_hi": float(sel.diffs[sel.choice].high),
                 "auto_best": cands[sel.best].label})

    # 3. oracle per family: its best cross-validated candidate, fitted per light
    oracle_seconds = 0.0
    if p.get("oracle", True):
        for fam in fams:
            ok = [c for c in fam.candidates if c.label in fits]
            if not ok:
                continue
            label = min(ok, key=lambda c: _mean_error(fits[c.label])).label
            ocfg = cfg.baseline() if label in is_base else cfg
            o_scores, secs = oracle_fit(build(cands[[c.label for c in cands].index(label)], sc, sd.prior),
                                        fd, sd, ocfg, label, cv=fits[label])
            oracle_seconds += secs
            cv = score_row(scorer, fits[label].scores, lam.scores)
            rows.append({**base, "experiment": "oracle", "model": label, "family": fam.name,
                         **score_row(scorer, o_scores, lam.scores), "cv_look": cv["look"],
                         "cv_look_lo": cv["look_lo"], "cv_look_hi": cv["look_hi"],
                         "gap": score_row(scorer, o_scores, lam.scores)["look"] - cv["look"],
                         "oracle_seconds": secs})

    # 4. the input ceiling
    ceiling_seconds = 0.0
    if p.get("ceiling", True):
        rcfg = C.RegressorConfig(**p.get("regressor", {}))
        f_feats = C.scene_features(fd.scene, fd.inputs, sd.prior)
        s_feats = f_feats if fd is sd else C.scene_features(sd.scene, sd.inputs, sd.prior)
        ranked = sorted((c for c in cands if c.label not in is_base),
                        key=lambda c: _mean_error(fits[c.label]))
        stacked = tuple(_stacked(build(c, sc, sd.prior), fits[c.label].fold_params, fd, sd, c.label)
                        for c in ranked[:int(p.get("stack", 2))])
        imgs, ceiling_seconds = C.cross_validated_images(
            f_feats, list(fd.inputs.light_names), fd.targets, fd.weight, fd.exposure, fd.folds,
            s_feats, list(sd.scorer.lights), rcfg, stacked)
        label = "input ceiling (MLP" + (" + " + ", ".join(t.name for t in stacked) if stacked else "") + ")"
        rows.append({**base, "experiment": "input_ceiling", "model": label,
                     "family": "regressor", "learner": "mlp", **score_row(scorer, scorer.score(imgs), lam.scores),
                     "n_features": int(f_feats.inputs().shape[-1]) + len(stacked),
                     "n_bases": int(f_feats.bases.shape[-2]) + len(stacked),
                     "stacked": "; ".join(t.name for t in stacked),
                     "features": "; ".join(f_feats.names[1] + f_feats.names[0]),
                     "ceiling_seconds": ceiling_seconds})
        # the best learned estimate of what per-pixel inputs allow, from a learner made for
        # tabular data (an estimate, not a bound: nothing bounds its capacity or its fit)
        if p.get("trees", True):
            tcfg = C.TreesConfig(**p.get("trees_config", {}))
            timgs, tsecs = C.trees_cross_validated_images(
                f_feats, list(fd.inputs.light_names), fd.targets, fd.weight, fd.exposure, fd.folds,
                s_feats, list(sd.scorer.lights), tcfg)
            ceiling_seconds += tsecs
            rows.append({**base, "experiment": "input_ceiling", "model": "input ceiling (gradient-boosted trees)",
                         "family": "regressor", "learner": "trees",
                         **score_row(scorer, scorer.score(timgs), lam.scores),
                         "n_features": int(f_feats.inputs().shape[-1]), "n_bases": 1, "stacked": "",
                         "features": "; ".join(f_feats.names[1] + f_feats.names[0]),
                         "ceiling_seconds": tsecs})

    # 5. Mitsuba's spp sweep and 6. the case's costs
    ref_secs = _stream_seconds(sc, scorer.lights, scorer.spp, defaults.SCORE_SEED)
    w, h = sc.resolution
    ns_per_sample = float(ref_secs.sum() / (np.sum(scorer.spp) * w * h) * 1e9)
    t0 = time.perf_counter()
    mrows = _mitsuba_rows(sc, sd, lam.scores, p.get("mitsuba_spp", (1, 4, 16)), ns_per_sample,
                          p.get("cost_res", 512))
    rows += [{**base, **r} for r in mrows]
    mitsuba_seconds = time.perf_counter() - t0
    train_secs = _stream_seconds(fd.scene, fd.fit_lights, [p["spp"]] * len(fd.fit_lights),
                                 defaults.TRUTH_SEED)
    rows.append({**base, "experiment": "case", "model": "", "family": "",
                 "truth_seconds": float(ref_secs.sum() + train_secs.sum()),
                 "reference_seconds": float(ref_secs.sum()), "training_seconds": float(train_secs.sum()),
                 "render_seconds_this_run": float(fd.truth_seconds + (sd.truth_seconds if sd is not fd else 0.0)),
                 "fit_seconds": fit_seconds, "refine_seconds": refine_seconds,
                 "oracle_seconds": oracle_seconds, "ceiling_seconds": ceiling_seconds,
                 "mitsuba_seconds": mitsuba_seconds, "ns_per_sample": ns_per_sample,
                 "score_spp_min": int(np.min(scorer.spp)), "score_spp_max": int(np.max(scorer.spp)),
                 "score_spp": " ".join(str(int(s)) for s in scorer.spp),
                 "stopped": " ".join(scorer.stopped), "lights": " ".join(scorer.lights),
                 "directions": " ".join(scorer.groups), "train_spp": p["spp"],
                 "n_candidates": len(cands), "auto_choice": chosen, **loss_ranking(fits),
                 "failed_models": "; ".join(f"{k}: {v}" for k, v in failed.items()),
                 "case_seconds": time.perf_counter() - t_task})
    return rows
