"""Run a fit end to end and write what a user reads: ``params.json``, ``report.json``,
``report.md`` with side-by-side images, and the loss curve.

``params.json`` (:mod:`difftrans.paramsfile`, format ``difftrans-params`` version 1) holds the
model name and options, each term's options, the parameters in physical units, the scene hash and
the library versions; it is what ``difftrans export`` reads. It is written last and atomically, so
an interrupted fit leaves none.
"""

from __future__ import annotations

import os
import platform
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .. import __version__, imageio, metrics, paramsfile
from ..errors import FieldError
from ..paramsfile import flatten_params
from ..render.model import prior_from_scene
from ..render.registry import baseline_model, make_model, scene_kind
from ..scene import Scene
from .fitting import (
    FitConfig,
    FitData,
    ModelFit,
    fit_model,
    forward_ms,
    prepare_data,
    refine_references,
    render_named,
    rescore,
)
from .optimize import FitResult
from .selection import Selection, candidate_passes, named_candidates, select

__all__ = ["FitOutcome", "fit_scene", "write_outputs", "params_document", "report_document",
           "baseline_fit", "clear_baseline", "fit_output_names"]


@dataclass
class FitOutcome:
    scene: Scene
    data: FitData
    fit: ModelFit
    lambert: ModelFit
    selection: Selection | None
    config: FitConfig
    seconds: float
    #: the report document, computed once (its intervals are bootstrapped) by :func:`report_document`
    document: dict | None = None
    #: extra measurements reported with the fit (e.g. the training-spp sensitivity)
    notes: dict = field(default_factory=dict)


def fit_scene(scene: Scene, model="auto", cfg: FitConfig = FitConfig(), *,
              options: dict | None = None, quick_selection: bool = False) -> FitOutcome:
    """Fit ``model`` (a name, ``auto``, or a list of names to compare) to ``scene`` and score it
    and the Lambert baseline.

    A list of two or more names fits each at its default options on the same folds and
    references and chooses between them by ``auto``'s rule (the outcome's ``selection`` holds
    every one, with its paired interval); a list of one name is that name.

    Models are built with the prior measured from the scene's passes (the depth-map thickness
    range, :func:`~difftrans.fit.fitting.measured_prior`); with ``cfg.adaptive`` the scoring
    references are extended until the look score's intervals are tight (then every fit is
    rescored against them).

    Raises:
        ValueError: unknown model/option, bad config, no held-out light, empty mask, black truth.
    """
    cfg.validate()
    t0 = time.perf_counter()
    prior = prior_from_scene(scene)
    sk = scene_kind(scene.kind)
    lambert_model = baseline_model(scene.kind, prior)
    pool = None
    if not isinstance(model, str):
        names = list(model)
        if not names or not all(isinstance(n, str) for n in names):
            raise FieldError("model", f"a model name, 'auto', or a list of names; got {model!r}.")
        if "auto" in names and len(names) > 1:
            raise FieldError("model", "'auto' already compares every candidate; name models to "
                             "compare, or auto alone.")
        if len(names) > 1:
            if options:
                raise FieldError("options", "options apply to one model; with several models each "
                                 "is fitted at its defaults (drop --option, or fit one model).")
            pool = named_candidates(names)
        model = names[0] if len(names) == 1 else "auto"
    if pool is not None:
        passes = candidate_passes(scene, pool=pool) | lambert_model.passes
    elif model == "auto":
        if options:
            raise FieldError("options", "--model auto chooses the options itself; drop --option.")
        passes = candidate_passes(scene, quick_selection) | lambert_model.passes
    else:
        passes = make_model(model, prior, **(options or {})).passes | lambert_model.passes
    data = prepare_data(scene, passes, cfg)
    # the scene kind's baseline: Lambert fitted on an object, "no fog" (the backdrop) on a fog
    lambert = baseline_fit(data, cfg)
    selection = None
    if model == "auto":
        selection, data = select(data, cfg, quick=quick_selection, lambert=lambert,
                                 fits={sk.baseline: lambert} if sk.fitted else None, pool=pool)
        fit = selection.chosen
    else:
        fit = fit_model(make_model(model, data.prior, **(options or {})), data, cfg)
        if cfg.adaptive:
            data = refine_references(data, [fit], lambert, cfg)
            fit = rescore(fit, data.scorer)
    lambert = rescore(lambert, data.scorer)
    outcome = FitOutcome(scene, data, fit, lambert, selection, cfg, time.perf_counter() - t0)
    if pool is not None:
        outcome.notes["compared"] = [c.label for c in pool]
    return outcome


def baseline_fit(data: FitData, cfg: FitConfig) -> ModelFit:
    """The look's baseline on ``data``'s scene (:func:`~difftrans.render.registry.scene_kind`):
    its baseline model fitted on the folds, or rendered at its clear parameters."""
    sk = scene_kind(data.scene.kind)
    if not sk.fitted:
        return clear_baseline(data)
    return fit_model(baseline_model(sk.name, data.prior), data, cfg.baseline(),
                     desc=f"{sk.label} baseline", final=False)


def clear_baseline(data: FitData) -> ModelFit:
    """An unfitted baseline (a fog scene's: the fog model at zero density, the backdrop
    unchanged), from the scene kind's ``clear`` parameters."""
    sk = scene_kind(data.scene.kind)
    if sk.fitted:
        raise FieldError("kind", f"a {sk.name} scene's baseline ({sk.baseline}) is fitted, not "
                                 f"rendered at fixed parameters; use baseline_fit.")
    model = baseline_model(sk.name, data.prior)
    p = sk.clear(model, data.prior)
    imgs = render_named(model, p, data.inputs, data.heldout)
    res = FitResult(None, np.zeros(1), 0, True, 0.0, 0.0, 0, "none")
    return ModelFit(model, p, res, imgs, data.scorer.score(imgs), {}, 0.0,
                    forward_ms(model, p, data.inputs), 0)


def _versions() -> dict:
    import jax
    import mitsuba

    return {"difftrans": __version__, "jax": jax.__version__, "mitsuba": mitsuba.__version__,
            "python": platform.python_version()}


def params_document(outcome: FitOutcome) -> dict:
    """The params.json content for the outcome's fit (:func:`difftrans.paramsfile.params_document`)."""
    f, sc = outcome.fit, outcome.scene
    return paramsfile.params_document(f.model, f.params, eta=sc.eta, boundary=sc.boundary.to_dict(),
                                      scene=sc.name, scene_hash=sc.hash(),
                                      material=sc.material.to_dict(), versions=_versions())


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        out[k] = list(v) if isinstance(v, tuple) else v
    return out


def _look(model_de: float, lambert_de: float) -> float:
    return float(metrics.look_score(model_de, lambert_de))


def _fold_rows(f: ModelFit, data: FitData) -> list[dict]:
    return [{"train": list(tr), "heldout": list(he), "status": r.status, "steps": r.steps,
             "best_loss": r.best_loss}
            for (tr, he), r in zip(data.folds, f.fold_results, strict=True)]


def _starts_doc(f) -> dict:
    """The fit's starts and nesting: the registry parent whose fit was nested into the starts,
    whether the nesting reproduces the parent exactly (and why not), and per fold which start's
    fit was chosen and how (training loss among one optimum, or inner validation)."""
    from ..render.nesting import nesting_notes
    from ..render.registry import parent_model

    parent = parent_model(f.model)
    notes = nesting_notes(f.model, parent) if parent is not None else []
    folds = [r.extra.get("starts", {}) for r in f.fold_results]
    return {"parent": f.parent, "registry_parent": parent.name if parent is not None else None,
            "exact": not notes, "nesting_notes": notes, "n_starts": f.n_starts,
            "per_fold": [{"chosen": s.get("chosen"), "method": s.get("method"),
                          "starts": s.get("starts"), "final_losses": s.get("final_losses")}
                         for s in folds]}


def report_document(outcome: FitOutcome) -> dict:
    """The report.json content (computed once per outcome)."""
    if outcome.document is None:
        outcome.document = _report_document(outcome)
    return outcome.document


def _report_document(outcome: FitOutcome) -> dict:
    f, lam, data = outcome.fit, outcome.lambert, outcome.data
    sc = data.scorer
    summary = sc.summary(f.scores, lam.scores)
    lsum = sc.summary(lam.scores, lam.scores)
    per_light = []
    for i, name in enumerate(data.heldout):
        row, lrow = f.heldout_scores[i], lam.heldout_scores[i]
        per_light.append({"light": name, "direction": sc.groups[i], "angle_deg": float(sc.angles[i]),
                          "score_spp": int(sc.spp[i]), "stopped": sc.stopped[i], **row,
                          "debiased_lab": summary["debiased_lab"]["per_light"][name],
                          "look": summary["look"]["per_light"][name],
                          "plain_look_score": _look(row["delta_e00_mean"], lrow["delta_e00_mean"]),
                          "lambert": lrow, "noise_floor": data.floor_per_light[i]})
    mean = dict(f.heldout_mean)
    look = summary["look"]["estimate"]
    plain_look = _look(mean["delta_e00_mean"], lam.heldout_mean["delta_e00_mean"])
    floor_de = data.floor["delta_e00_mean"]
    train_de = f.train_mean.get("delta_e00_mean", float("nan"))
    doc = {
        "model": f.model.name, "model_options": _jsonable(f.model.options),
        "scene": outcome.scene.name, "scene_hash": outcome.scene.hash(),
        "resolution": list(outcome.scene.resolution),
        "validation": (f"{len(data.folds)}-fold cross-validation by light (every light scored once, "
                       "by the fold that held it out)") if len(data.folds) > 1 else "the scene's split",
        "folds": _fold_rows(f, data),
        "train_lights": list(data.train), "heldout_lights": list(data.heldout),
        "per_light": per_light, **mean, "look_score": look, "plain_look_score": plain_look,
        "scores": summary, "mean": mean,
        "lambert": {**lam.heldout_mean, "scores": lsum, "per_light": lam.heldout_scores,
                    "params": flatten_params(lam.fold_params[0]) if lam.fold_params else {}},
        "noise_floor": {**data.floor, "score_spp": [int(x) for x in sc.spp],
                        "spp_each_half": [int(x) // 2 for x in sc.spp]},
        "ceiling": summary["ceiling"],
        "floor_flag": bool(metrics.floor_flag(floor_de, lam.heldout_mean["delta_e00_mean"])),
        "reference": sc.describe() | {"train_spp": data.train_spp,
                                      "adaptive": outcome.config.adaptive,
                                      "target_half_width": outcome.config.target,
                                      "score_spp_cap": outcome.config.score_spp},
        "train": {**f.train_mean, "against": f"training renders ({data.train_spp} spp, noisy)"},
        "overfit_gap_delta_e00": float(mean["delta_e00_mean"] - train_de),
        "fit_seconds": f.fit_seconds, "forward_ms": f.forward_ms, "n_params": f.n_params,
        "steps": f.result.steps, "converged": f.result.converged, "status": f.result.status,
        "status_reason": f.result.reason, "best_step": f.result.best_step,
        "compile_seconds": f.result.compile_seconds, "step_compiles": f.result.compiles,
        "loss_curve": [float(x) for x in f.result.losses],
        "restarts": f.restarts,
        "starts": _starts_doc(f),
        **({"regularisation": f.regularisation} if f.regularisation else {}),
        "params": flatten_params(f.params),
        "config": _config_dict(outcome.config),
        "truth_seconds": data.truth_seconds, "total_seconds": outcome.seconds,
        **({"notes": outcome.notes} if outcome.notes else {}),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "versions": _versions(),
    }
    if outcome.selection is not None:
        sel = outcome.selection
        doc["selection"] = {"chosen": sel.chosen_label, "best": sel.best_label,
                            "margin_debiased_lab": sel.margin,
                            "rule": "the cheapest candidate whose paired-bootstrap upper bound on "
                                    "(E - E_best) is below the margin (E: debiased RMS ΔE*ab); "
                                    "cheapest by the registry's cost rank (passes and parameters), "
                                    "not by the measured forward ms shown beside it",
                            "frontier": sel.frontier(sc, lam),
                            **({"compared": outcome.notes["compared"]}
                               if "compared" in outcome.notes else {})}
        for row in doc["selection"]["frontier"]:
            row["plain_look_score"] = _look(row["heldout_delta_e00"], lam.heldout_mean["delta_e00_mean"])
    return doc


def _config_dict(cfg: FitConfig) -> dict:
    d = asdict(cfg)
    return d


def _panel(gt, model, lam, weight, exposure):
    de = metrics.delta_e2000_map(model, gt, weight, exposure)
    heat = imageio.false_colour(np.where(weight > 0, de, 0.0), weight > 0, cmap="magma", vmin=0, vmax=10)
    return np.concatenate([imageio.tonemap(gt, exposure), imageio.tonemap(model, exposure),
                           imageio.tonemap(lam, exposure), heat], axis=1)


#: the fixed files of a fit's output folder (``heldout_<light>.png`` panels besides)
_FIT_FILES = ("loss_curve.png", "report.json", "report.md", "params.json")


def fit_output_names(lights) -> list[str]:
    """The files :func:`write_outputs` writes for held-out ``lights`` (names), params.json last."""
    return [f"heldout_{name}.png" for name in lights] + list(_FIT_FILES)


def write_outputs(outcome: FitOutcome, out: str, *, overwrite: bool = False) -> dict[str, str]:
    """Write report.json, report.md, images and (last) params.json under ``out``.

    The folder's ``difftrans-outputs.json`` (:class:`difftrans.imageio.OutputFolder`) records the
    files; an earlier fit's files that this one does not rewrite (held-out panels of other
    lights) are removed, nothing else is. Every file name is checked before anything is written.

    Raises:
        ValueError: ``out`` is a file or not writable; a held-out light's name is not a plain
            file name; ``out`` holds files difftrans did not write (unless ``overwrite``: then
            files of the names written here are replaced, and nothing else is touched).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = imageio.OutputFolder(out, "fit", overwrite=overwrite, field="out")
    data, f, lam = outcome.data, outcome.fit, outcome.lambert
    names = fit_output_names(data.heldout)
    panels = names[:len(data.heldout)]
    folder.check_names(names)
    # everything computed before the first byte is written
    doc = report_document(outcome)
    md = _markdown(doc, panels)
    params = params_document(outcome)
    folder.begin(names)
    for i, name in enumerate(panels):
        exposure = metrics.exposure_from(data.refs[i], data.weight)
        panel = _panel(data.refs[i], f.heldout_images[i], lam.heldout_images[i], data.weight, exposure)
        panel = np.repeat(np.repeat(panel, max(1, 128 // panel.shape[0]), 0), max(1, 128 // panel.shape[0]), 1)
        imageio.write_png(folder.path(name), panel)
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
    ax.semilogy(np.maximum(f.result.losses, 1e-12), label=f.model.name)
    if lam.result.steps:
        ax.semilogy(np.maximum(lam.result.losses, 1e-12), label="lambert", alpha=0.7)
    ax.set_xlabel("optimiser step")
    ax.set_ylabel(f"training loss ({outcome.config.loss})")
    ax.legend()
    fig.tight_layout()
    try:
        imageio.atomic_write(folder.path("loss_curve.png"), lambda tmp: fig.savefig(tmp, format="png"))
    finally:
        plt.close(fig)
    imageio.write_json(folder.path("report.json"), doc)
    imageio.atomic_write(folder.path("report.md"), lambda tmp: _write_text(tmp, md))
    imageio.write_json(folder.path("params.json"), params)
    folder.commit(names)
    return {"report": folder.path("report.md"), "params": folder.path("params.json"),
            "json": folder.path("report.json")}


def _write_text(path: str, text: str) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)


_STATUS = {"converged": "converged", "budget": "step budget", "diverged": "DIVERGED"}


def _fmt(x, nd=3):
    return "nan" if x is None or not np.isfinite(x) else f"{x:.{nd}f}"


def _iv(d: dict, nd: int = 3) -> str:
    return f"{_fmt(d['estimate'], nd)} [{_fmt(d['low'], nd)}, {_fmt(d['high'], nd)}]"


def _markdown(doc: dict, images: list[str]) -> str:
    lam, sc, ref = doc["lambert"], doc["scores"], doc["reference"]
    ceil = doc["ceiling"]["debiased"]
    lines = [
        f"# difftrans fit: `{doc['model']}` on `{doc['scene']}`", "",
        f"Scored on the held-out lights, every light the fit did not see ({doc['validation']}): "
        f"{', '.join(doc['heldout_lights'])}. Reference: Mitsuba `{ref['truth'].get('integrator', {}).get('type', '?')}` "
        f"({ref['truth'].get('variant', '?')}, Russian roulette from depth "
        f"{ref['truth'].get('integrator', {}).get('rr_depth', '?')}), two independent halves per light, "
        f"{min(ref['spp'])}–{max(ref['spp'])} spp ({'adaptive' if ref['adaptive'] else 'fixed'}); "
        f"intervals are {int(100 * ref['level'])} % bootstrap intervals over {ref['tile']}-px tiles.",
        "",
        "| | look (debiased) | debiased ΔE*ab | ΔE00 (plain) | JND share | FLIP | S-CIELAB ΔE00 |",
        "|---|---|---|---|---|---|---|",
        f"| **{doc['model']}** | {_iv(sc['look'])} | {_iv(sc['debiased_lab'])} | {_iv(sc['plain_de00'])} | "
        f"{_fmt(doc['jnd_share'])} | {_fmt(doc['flip_mean'])} | {_iv(sc['scielab_de00'])} |",
        f"| Lambert (best fit) | 0 | {_iv(lam['scores']['debiased_lab'])} | {_iv(lam['scores']['plain_de00'])} | "
        f"{_fmt(lam['jnd_share'])} | {_fmt(lam['flip_mean'])} | {_iv(lam['scores']['scielab_de00'])} |",
        f"| a perfect model (ceiling) | {_fmt(ceil['value'])} | {_fmt(ceil['perfect_error'])} | | | | |",
        "",
        "look = 1 − √D(model)/√D(Lambert), D the debiased squared CIELAB error (the product of the "
        "model's differences to two independent reference halves, which is unbiased for the error "
        "against the true image): 1 is the true image, 0 an opaque shader. "
        + (f"**The ceiling is below 0.9 ({_fmt(ceil['value'])}): this reference cannot show a 90 % "
           "look; raise --score-spp.**" if ceil["below_0.9"] else ""),
        "",
        "| direction | look | debiased ΔE*ab |", "|---|---|---|",
    ]
    for g in sc["look"]["per_direction"]:
        lines.append(f"| {g} | {_iv(sc['look']['per_direction'][g])} | {_iv(sc['debiased_lab']['per_direction'][g])} |")
    lines += ["", "| light | direction | spp | stopped | look | debiased ΔE*ab | ΔE00 |", "|---|---|---|---|---|---|---|"]
    for r in doc["per_light"]:
        lines.append(f"| {r['light']} | {r['direction']} | {r['score_spp']} | {r['stopped']} | {_iv(r['look'])} | "
                     f"{_iv(r['debiased_lab'])} | {_fmt(r['delta_e00_mean'])} |")
    lines += [
        "",
        f"Training lights ({doc['train'].get('against', '')}): ΔE00 {_fmt(doc['train'].get('delta_e00_mean'))}.",
        "",
        f"Parameters: {doc['n_params']}; fit {_fmt(doc['fit_seconds'], 1)} s ({doc['steps']} steps, "
        f"{_STATUS[doc['status']]}); forward {_fmt(doc['forward_ms'], 2)} ms "
        "per frame (one light, median of 5, this machine).",
        "",
    ]
    st = doc.get("starts") or {}
    if st.get("registry_parent"):
        how = "exactly" if st["exact"] else "approximately (" + "; ".join(st["nesting_notes"]) + ")"
        used = "nested into its starts" if st.get("parent") else "not used (--no-nest)"
        chosen = ", ".join(f"{p['chosen']} ({p['method']})" for p in st["per_fold"])
        lines += [f"Starts: {st['n_starts']} per fit; the parent `{st['registry_parent']}` (which this "
                  f"model contains {how}) {used}; chosen per fold: {chosen}.", ""]
    else:
        lines += ["Starts: this model has no registry parent (it contains no simpler family).", ""]
    if doc["status"] == "diverged":
        lines += [f"**The fit diverged** ({doc['status_reason']}): the parameters are the best iterate "
                  f"(step {doc['best_step']}); lower --lr or use --optimizer lbfgs.", ""]
    if doc.get("selection"):
        sel = doc["selection"]
        title = (f"## Comparison of {', '.join(f'`{n}`' for n in sel['compared'])}: chose "
                 if sel.get("compared") else "## Model selection: chose ")
        lines += [f"{title}`{sel['chosen']}` (best: `{sel['best']}`)", "",
                  f"Rule: {sel['rule']}; margin {_fmt(sel['margin_debiased_lab'], 2)}.", "",
                  "| candidate | params | forward ms | debiased ΔE*ab | E − E_best | look | within margin |",
                  "|---|---|---|---|---|---|---|"]
        for r in sel["frontier"]:
            mark = " **←**" if r["chosen"] else ""
            lines.append(f"| {r['label']}{mark} | {r['n_params']} | {_fmt(r['forward_ms'], 2)} | "
                         f"{_iv(r['debiased_lab'])} | {_iv(r['difference_to_best'])} | {_iv(r['look'])} | "
                         f"{'yes' if r['within_margin'] else 'no'} |")
        lines.append("")
    if doc.get("restarts"):
        rs = doc["restarts"]
        lines += [f"Restarts: {rs['count']} random starts, held-out ΔE00 "
                  f"{_fmt(rs['heldout_delta_e00_min'])} … {_fmt(rs['heldout_delta_e00_max'])} "
                  f"(std {_fmt(rs['heldout_delta_e00_std'])}).", ""]
    lines += ["## Held-out lights", "", "ground truth | model | Lambert | ΔE00 (0–10)", ""]
    for im in images:
        lines.append(f"![{im}]({im})")
    lines += ["", "![loss curve](loss_curve.png)", "", "## Parameters", "", "| parameter | value |",
              "|---|---|"]
    for k, v in doc["params"].items():
        lines.append(f"| {k} | {np.round(np.asarray(v), 4).tolist()} |")
    return "\n".join(lines) + "\n"
