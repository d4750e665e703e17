"""Model selection — "model no more than a scene needs".

``auto`` fits the candidates from the cheapest to the richest and keeps the **cheapest whose
paired-bootstrap upper bound on (E_candidate − E_best) is below a practical margin** (default
0.5 debiased ΔE*ab, ``FitConfig.margin``). E is the debiased RMS ΔE*ab of the held-out images
against the two-half reference; every candidate is scored against the same reference and its
error difference to the best is resampled on the same tiles, so the reference noise they share
cancels (:func:`difftrans.estimate.select_paired`). "Cheapest" is the candidate order, by
construction (passes and parameters grow along it); measured milliseconds are reported beside it,
never used to order, so timing jitter cannot decide.

The candidates come from the model registry (:data:`difftrans.render.registry.MODELS`, each
model's ``candidates`` in the order of its ``cost`` rank). Candidates are fitted on the folds
only; the chosen one is then fitted on all lights for its exported parameters.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import FieldError
from ..render.model import Model, Prior, prior_from_scene
from ..render.registry import Candidate, candidate_specs, make_model, spec
from ..scene import Scene
from .fitting import FitConfig, FitData, ModelFit, fit_final, fit_model, refine_references, rescore
from .scoring import interval_dict

__all__ = ["Candidate", "Selection", "candidates", "build", "select", "candidate_passes"]


def build(cand: Candidate, scene: Scene, prior: Prior | None = None) -> Model:
    """A candidate's model, scene-scaled by ``prior`` (default: the scene's)."""
    return make_model(cand.model, prior or prior_from_scene(scene), **dict(cand.options))


def candidates(scene: Scene, quick: bool = False) -> list[Candidate]:
    """The candidate list for a scene, cheapest first (by construction, before measuring): read
    from the model registry (:func:`difftrans.render.registry.candidate_specs`)."""
    return candidate_specs(scene.kind, quick)


@dataclass
class Selection:
    """The auto choice and its frontier.

    Attributes:
        fits: [(label, ModelFit)] in candidate order (scored against the final references).
        paired: :class:`difftrans.estimate.Selection` (errors and differences with intervals).
    """

    chosen: ModelFit
    chosen_label: str
    fits: list
    paired: object
    margin: float

    @property
    def best_label(self) -> str:
        return self.fits[self.paired.best][0]

    def frontier(self, scorer, lambert: ModelFit) -> list[dict]:
        rows = []
        for i, (label, f) in enumerate(self.fits):
            look = scorer.look(f.scores, lambert.scores).overall
            rows.append({"label": label, "model": f.model.name, "options": f.model.options,
                         "n_params": f.n_params, "forward_ms": f.forward_ms,
                         "fit_seconds": f.fit_seconds,
                         "debiased_lab": interval_dict(self.paired.errors[i]),
                         "difference_to_best": interval_dict(self.paired.diffs[i]),
                         "look": interval_dict(look),
                         "heldout_delta_e00": f.heldout_mean["delta_e00_mean"],
                         "heldout_flip": f.heldout_mean["flip_mean"],
                         "within_margin": bool(self.paired.diffs[i].high < self.margin) or i == self.paired.best,
                         "best": i == self.paired.best, "chosen": label == self.chosen_label})
        return rows


def select(data: FitData, cfg: FitConfig, *, quick: bool = False, fits: dict | None = None,
           labels: list[str] | None = None, lambert: ModelFit | None = None,
           final: bool = True, pool: list[Candidate] | None = None) -> tuple[Selection, FitData]:
    """Fit every candidate, refine the references where ``cfg.adaptive``, and pick (see the module
    docstring).

    Args:
        fits: already fitted candidates by label (e.g. the Lambert baseline), reused.
        labels: restrict the candidates to these labels (in their cheapest-first order).
        lambert: the baseline (for the adaptive references' look intervals; default: the
            ``lambert`` candidate).
        final: fit the chosen candidate on all lights (its exported parameters).
        pool: the candidates (default: the registry's, :func:`candidates`), e.g.
            :func:`named_candidates` for a comparison of models the user named.

    Returns:
        (the selection, the data with the final references).
    """
    fits = dict(fits or {})
    done = []
    pool = list(pool) if pool is not None else candidates(data.scene, quick)
    if labels is not None:
        unknown = set(labels) - {c.label for c in pool}
        if unknown:
            raise FieldError("labels", f"unknown candidate(s) {sorted(unknown)}; "
                             f"known: {[c.label for c in pool]}.")
        pool = [c for c in pool if c.label in labels]
    if not pool:
        raise FieldError("labels", "no candidate left to select from.")
    for cand in pool:
        if cand.label not in fits:
            fits[cand.label] = fit_model(build(cand, data.scene, data.prior), data, cfg,
                                         desc=cand.label, final=False)
        done.append((cand.label, fits[cand.label]))
    base = lambert or fits.get("lambert") or done[0][1]
    if cfg.adaptive:
        best = min(done, key=lambda lf: lf[1].scores.sums["d_lab"].mean())[1]
        data = refine_references(data, [best], base, cfg)
        done = [(lab, rescore(f, data.scorer)) for lab, f in done]
    paired = data.scorer.select([f.scores for _, f in done], cfg.margin)
    label, chosen = done[paired.choice]
    if final:
        chosen = fit_final(chosen, data, cfg, desc=label)
        done[paired.choice] = (label, chosen)
    return Selection(chosen=chosen, chosen_label=label, fits=done, paired=paired,
                     margin=cfg.margin), data


def candidate_passes(scene: Scene, quick: bool = False, pool: list[Candidate] | None = None) -> frozenset:
    """Union of the passes of every candidate (built once for the whole selection)."""
    out = frozenset()
    for c in pool if pool is not None else candidates(scene, quick):
        out |= build(c, scene).passes
    return out


def named_candidates(names) -> list[Candidate]:
    """Candidates for the models ``names`` at their default options (a comparison the user asked
    for: ``difftrans fit --model A --model B``), cheapest first by the registry's cost rank, as
    ``auto`` orders its own; FieldError naming ``model`` for an unknown or repeated name."""
    names = list(names)
    if len(set(names)) != len(names):
        raise FieldError("model", f"a model is named twice in {names}; name each once.")
    specs = [spec(n) for n in names]
    kinds = {m.scene_kind for m in specs}
    if len(kinds) > 1:
        raise FieldError("model", f"{names} mixes models for object and fog scenes; compare models "
                         "of one kind.")
    return [Candidate(label=m.name, model=m.name) for m in sorted(specs, key=lambda m: m.cost)]
