"""The main job: fit a trick's parameters to Mitsuba ground truth and score it on lights the fit
did not see.

Flow (every stage cached):

1. **Ground truth, rendered once.** Training targets: one render per light at ``spp`` (cheap,
   noisy; its own seed). Scoring references: for every scored light, two independent halves of
   one render stream (:func:`difftrans.truth.render_halves`) — rendered progressively when
   ``adaptive`` (see :func:`refine_references`). With cross-validation every light is both a
   training target (in the other folds) and a scored light (in its own fold): each is rendered
   once and serves both.
2. **Passes** for every light, and the prior with the *measured* depth-map thickness range
   (:func:`measured_prior`: the 99th percentile of the light maps' thickness over the object).
3. **Fits.** ``folds = K``: every light is held out once; each fold fits on the other lights
   (held-out lights get weight 0 in the loss, so every fold has the same shapes and reuses one
   compiled step) and renders its held-out ones; a final fit on all lights gives the parameters a
   user exports. ``folds = 0``: the scene's own split (train / held-out lights), one fit.
   The loss is ``log`` by default; ``lab`` is the score's own quantity (the debiased CIELAB error
   of the two training halves, :mod:`difftrans.fit.losses`); the optimiser stops on a convergence test, the
   step budget only caps it (:mod:`difftrans.fit.optimize`).
   **Starts**: the model's physical guess, its **parent's fit nested** into it (the registry's
   simpler model it contains, fitted on the same fold: :mod:`difftrans.render.nesting`),
   ``restarts`` random starts and any given ones. A fit never returns an iterate whose training
   loss is above the best start's; among the starts' fits that meet that, distinct optima are
   chosen by **inner validation** (fitted again on part of the fold's training lights from the
   same start, scored on the rest), never by training loss (:func:`choose_start`).
4. **Scores** of the held-out images (:class:`~difftrans.fit.scoring.Scorer`): debiased error and
   look score with intervals over tiles × lights, per direction class, plain ΔE00 / JND / FLIP,
   the ceiling; the Lambert baseline is fitted and scored the same way.

Conventions: images [L, H, W, 3] linear radiance; masks [H, W] coverage; seconds and ms wall time
on this machine; parameters reported in physical units (the constrained values).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from .. import defaults
from ..errors import FieldError
from ..paramsfile import flatten_params
from ..passes import PassOptions, SceneInputs, build_coverage, build_inputs
from ..render.buffers import resolve
from ..render.constraints import (
    count_params,
)
from ..render.model import Model, Prior, prior_from_scene
from ..scene import Scene
from ..truth import render_halves, render_progressive
from .folds import make_folds
from .losses import LOSSES, exposure_of, light_exposures
from .optimize import OPTIMIZERS, FitResult
from .scoring import COVERAGE_SUPERSAMPLE, Scorer, Scores, direction_class, light_angles
from .solve import batch_offset, loss_at, objectives, run_fit

__all__ = ["FitConfig", "FitData", "ModelFit", "prepare_data", "synthetic_data", "fit_model",
           "forward_ms", "flatten_params", "render_named", "heldout_images", "score_mask", "jitted", "jitted_one", "objectives",
           "measured_prior", "refine_references", "rescore", "fit_final", "fit_folds", "ParentFit"]


@dataclass(frozen=True)
class FitConfig:
    """Settings of a fit.

    Attributes:
        spp: samples per pixel of the training ground truth.
        score_spp: samples per pixel of the scoring references (both halves together): the cap
            when ``adaptive``, else the fixed count.
        steps: the optimiser's iteration cap (it stops earlier on its convergence test).
        optimizer: ``auto`` (``lm`` for small models, ``lbfgsb`` for tables), ``lm``,
            ``lbfgsb``, ``adam`` or ``lbfgs`` (see :mod:`difftrans.fit.optimize`).
        lr: Adam's learning rate.
        loss: ``lab`` (the score's debiased CIELAB error), ``log``, ``srgb``, ``l2`` or ``flip``
            (see :mod:`difftrans.fit.losses`).
        restarts: random initial guesses in addition to the physical one and the parent's fit.
        seed: seed of the random starts (and of the bootstrap).
        tol: relative decrease that counts as converged.
        nest: also start from the parent model's fit (:mod:`difftrans.render.nesting`).
        smoothness: weight of the ramp smoothness regulariser.
        passes: pass resolutions (supersampling, shadow-map and UV resolution).
        truth_seed: stream seed of the training ground truth.
        folds: cross-validation folds by light (every light held out once); 0 = the scene's
            split; ``"loo"`` = leave one light out.
        adaptive: render the scoring references progressively until the look score's interval
            half-width per light reaches ``target`` (or stops shrinking, or ``score_spp``).
        min_score_spp: the first round of an adaptive reference.
        target: the half-width the adaptive references aim for (look score, unitless).
        margin: ``auto``'s practical margin, debiased ΔE*ab.
        ppd: pixels per degree of the perceptual metrics (S-CIELAB).
        tile: tile side of the bootstrap, pixels.
        bootstrap: bootstrap resamples.
        pass_spp: samples per pixel of one ground-truth pass (None: the truth layer's default,
            :func:`difftrans.truth.settings.default_pass_spp`; references are whole pass pairs).
        regularise: ``fixed`` (a regularised model's penalty weights as given) or ``cv`` (chosen
            per fold by cross-validation within that fold's training lights — nested, never on a
            scored light — :func:`difftrans.fit.regularisation.choose_weights`; the final fit's
            on all lights; reported per fold).
    """

    spp: int = defaults.TRAIN_SPP
    score_spp: int = defaults.SCORE_SPP
    steps: int = defaults.STEPS
    optimizer: str = defaults.OPTIMIZER
    lr: float = defaults.LR
    loss: str = defaults.LOSS
    restarts: int = 0
    seed: int = 0
    tol: float = defaults.TOL
    smoothness: float = 0.0
    passes: PassOptions = field(default_factory=PassOptions)
    truth_seed: int = defaults.TRUTH_SEED
    folds: int | str = defaults.FOLDS
    adaptive: bool = True
    min_score_spp: int = defaults.MIN_SCORE_SPP
    target: float = defaults.TARGET_HALF_WIDTH
    margin: float = defaults.MARGIN
    ppd: float = 67.0
    tile: int = 8
    bootstrap: int = 2000
    pass_spp: int | None = None
    regularise: str = "fixed"
    nest: bool = True
    #: extra directional lights over the sphere that only train (never scored, never held out)
    train_directions: int = 0
    #: samples per pixel of their ground truth (two halves; the loss tolerates the noise)
    train_directions_spp: int = 16

    def validate(self):
        if self.optimizer not in OPTIMIZERS:
            raise FieldError("optimizer", f"use one of {', '.join(OPTIMIZERS)}, got {self.optimizer!r}.")
        if self.loss not in LOSSES:
            raise FieldError("loss", f"use one of {', '.join(LOSSES)}, got {self.loss!r}.")
        for name in ("spp", "score_spp", "steps", "min_score_spp", "tile", "bootstrap"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise FieldError(name, f"must be a whole number >= 1, got {v!r}.")
        if self.score_spp < 2:
            raise FieldError("score_spp", "needs >= 2 (two independent halves).")
        if isinstance(self.restarts, bool) or not isinstance(self.restarts, int) or self.restarts < 0:
            raise FieldError("restarts", f"must be a whole number >= 0, got {self.restarts!r}.")
        if self.folds != "loo" and (isinstance(self.folds, bool) or not isinstance(self.folds, int)
                                    or self.folds < 0 or self.folds == 1):
            raise FieldError("folds", f"use 0 (the scene's split), a number of folds >= 2, or 'loo', "
                             f"got {self.folds!r}.")
        for name in ("lr", "tol", "smoothness", "target", "margin", "ppd"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
                raise FieldError(name, f"must be a finite number, got {v!r}.")
        if self.lr <= 0:
            raise FieldError("lr", f"the learning rate must be > 0, got {self.lr!r} (e.g. --lr 0.05).")
        if self.tol < 0 or self.smoothness < 0 or self.margin < 0:
            raise FieldError("tol", f"tolerance, smoothness and margin must be >= 0, got tol {self.tol!r}, "
                             f"smoothness {self.smoothness!r}, margin {self.margin!r}.")
        for name, lo in (("train_directions", 0), ("train_directions_spp", 2)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise FieldError(name, f"must be a whole number >= {lo}, got {v!r}.")
        if self.train_directions > 256:
            raise FieldError("train_directions", f"at most 256 (each is a ground-truth render), got "
                             f"{self.train_directions!r}.")
        if not isinstance(self.nest, bool):
            raise FieldError("nest", f"expected true or false, got {self.nest!r}.")
        if self.regularise not in ("fixed", "cv"):
            raise FieldError("regularise", f"use 'fixed' or 'cv', got {self.regularise!r}.")
        if self.pass_spp is not None and (isinstance(self.pass_spp, bool) or not isinstance(self.pass_spp, int)
                                          or self.pass_spp < 1):
            raise FieldError("pass_spp", f"must be a whole number >= 1 or None, got {self.pass_spp!r}.")
        if self.target <= 0 or self.ppd <= 0:
            raise FieldError("target", f"the interval target and ppd must be > 0, got {self.target!r}, "
                             f"{self.ppd!r}.")
        return self

    def baseline(self) -> FitConfig:
        """The settings of the best-fit Lambert baseline: this config with the default optimiser
        and learning rate, so the baseline never depends on the choices made for the model."""
        return replace(self, optimizer=defaults.OPTIMIZER, lr=defaults.LR, restarts=0)

    @property
    def cross_validated(self) -> bool:
        return self.folds != 0


@dataclass
class FitData:
    """Everything a fit and its scoring read, for one scene view.

    Attributes:
        fit_lights: the lights with training targets, in ``targets`` order.
        targets: [Lf, H, W, 3] training ground truth.
        folds: (training lights, held-out lights) per fold (one fold for the scene's split).
        scorer: the scoring references of the scored lights (every light with folds).
        weight: [H, W] the loss and score weight (aligned coverage, see :mod:`.scoring`).
        film: [H, W] the scale from the model's pixel-centre coverage to the film's.
        prior: the prior the models were built with (measured thickness range).
        halves: (a, b) [Lf, H, W, 3] two independent training renders whose mean is ``targets``
            (the ``lab`` loss's dual-buffer product), or None (one render: a plain loss).
        exposures: [Lf] the ``lab`` loss's exposure per light (None: from the targets).
        memo: the fits' shared cache (parent fits, image Jacobians; see :func:`fit_model`).
    """

    scene: Scene
    inputs: SceneInputs
    fit_lights: tuple
    targets: np.ndarray
    folds: tuple
    scorer: Scorer
    weight: np.ndarray
    film: np.ndarray
    exposure: float
    prior: Prior
    truth_seconds: float = 0.0
    train_spp: int = 0
    #: False for :func:`synthetic_data` (nothing to render: references cannot be refined)
    rendered: bool = True
    halves: tuple | None = None
    exposures: np.ndarray | None = None
    #: fits and image Jacobians shared by the fits on this data (parents fitted once, nested
    #: into every child): never copied by ``dataclasses.replace``, so changed data starts empty
    memo: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def light_exposures(self) -> np.ndarray:
        """[Lf] the per-light exposure of the ``lab`` loss (:func:`~.losses.light_exposures`)."""
        if self.exposures is None:
            self.exposures = light_exposures(self.targets, self.weight, self.halves)
        return self.exposures

    def subset(self, names) -> FitData:
        """The data restricted to the lights ``names``: their targets, halves and exposures, one
        fold that fits them and scores them (the oracle's per-light data: the capacity of a
        family on the light it sees)."""
        names = tuple(names)
        key = ("subset", names)
        if key not in self.memo:  # one subset per light set: its own fits' memo is kept too
            idx = [self.fit_lights.index(n) for n in names]
            self.memo[key] = replace(
                self, fit_lights=names, targets=self.targets[idx],
                halves=None if self.halves is None else tuple(h[idx] for h in self.halves),
                exposures=self.light_exposures()[idx], folds=((names, names),),
                scorer=self.scorer.restrict(names))
        return self.memo[key]

    # ---- views used by reports, study and bench --------------------------------------------
    @property
    def heldout(self) -> tuple:
        """The scored lights (each scored by the fold that held it out)."""
        return self.scorer.lights

    @property
    def train(self) -> tuple:
        """The lights of the final fit (all lights with folds; the scene's training lights)."""
        return self.fit_lights

    @property
    def refs(self) -> np.ndarray:
        return self.scorer.combined

    @property
    def floor_per_light(self) -> list:
        return self.scorer.reference()["floor"]

    @property
    def floor(self) -> dict:
        rows = self.floor_per_light
        return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


@dataclass
class ModelFit:
    """A fitted model and its scores.

    Attributes:
        params: the exported parameters: the final fit on all of ``data.fit_lights`` (folds), or
            the split's fit; None when only the folds were fitted (``final=False``).
        result: the optimisation of ``params`` (else of the first fold).
        fold_params / fold_results: per fold, the best start's parameters and optimisation.
        heldout_images: [Ls, H, W, 3] each scored light rendered by the fold that held it out.
        scores: the scores of those images (:class:`~difftrans.fit.scoring.Scores`).
    """

    model: Model
    params: dict | None
    result: FitResult
    heldout_images: np.ndarray
    scores: Scores
    train_mean: dict
    fit_seconds: float
    forward_ms: float
    n_params: int
    fold_params: list = field(default_factory=list)
    fold_results: list = field(default_factory=list)
    restarts: dict = field(default_factory=dict)
    #: per fold (and ``"final"``) the penalty weights chosen by nested cross-validation
    regularisation: dict = field(default_factory=dict)
    #: starts per fit (the physical guess, the nested parent, random and given ones)
    n_starts: int = 1
    #: the registry parent whose fit was nested into the starts (None: a root, or nesting off)
    parent: str | None = None

    @property
    def heldout_scores(self) -> list:
        return self.scores.plain

    @property
    def heldout_mean(self) -> dict:
        return self.scores.plain_mean


def score_mask(inputs: SceneInputs) -> np.ndarray:
    """[H, W] the model's own pixel coverage (its supersampled object mask, box-filtered)."""
    s = inputs.buffers.screen
    return np.asarray(resolve(s.mask[..., None], s.supersample)[..., 0])


def _alignment(scene: Scene, inputs: SceneInputs) -> tuple[np.ndarray, np.ndarray]:
    """(weight, film): the film's coverage where the model covers, and coverage / model coverage."""
    own = score_mask(inputs)
    cov = build_coverage(scene, COVERAGE_SUPERSAMPLE)
    covered = own > 0
    weight = np.where(covered, cov, 0.0).astype(np.float32)
    film = np.where(covered, cov / np.where(covered, own, 1.0), 0.0).astype(np.float32)
    if not (weight > 0).any():
        raise FieldError("mask", "the object covers no pixel of the image; nothing to fit.")
    return weight, film


def measured_prior(scene: Scene, inputs: SceneInputs | None = None, percentile: float = 99.0) -> Prior:
    """The scene's prior with the thickness range a ramp spans set from the measured thickness.

    Per light, the ``percentile`` of the depth-map thickness over the object's back-lit pixels
    (n·l < −0.2: where transmitted light is what the pixel shows; lights that back-light fewer
    than 2 % of the pixels are skipped, e.g. an edge-on light's few rim pixels); the range is the
    median over the lights, capped at ln(100)/σtr,min, the thickness beyond which diffusion
    theory leaves under 1 % of the light (T ∝ exp(−σtr t)). Without depth maps or back-lit pixels: the prior of
    :func:`~difftrans.render.model.prior_from_scene` (twice the bounding radius). On ear_slab
    (1–6 mm thick) this spans a few mm instead of the bounding sphere's 40.
    """
    from ..render.lights import incident
    from ..render.shadowmap import depth_thickness

    prior = prior_from_scene(scene)
    if inputs is None or inputs.lights.depth_map is None:
        return prior
    s = inputs.buffers.screen
    m = np.asarray(s.mask) > 0

    def per_light(light):
        wi, _, _ = incident(light.light, s.position)
        return depth_thickness(light.depth_map, s.position), jnp.sum(wi * s.normal, axis=-1)

    t, nl = (np.asarray(x) for x in jax.vmap(per_light)(inputs.lights))
    back = m[None] & (nl < -0.2)
    per = [float(np.percentile(ti[bi], percentile)) for ti, bi in zip(t, back, strict=True)
           if bi.sum() >= 0.02 * m.sum()]
    if not per:
        return prior
    p = float(np.median(per))
    cap = float(np.log(100.0) / max(float(np.min(scene.material.sigma_tr)), 1e-6))
    p = min(p, cap)
    if not np.isfinite(p) or p <= 1e-3:
        return prior
    return replace(prior, thickness_scale=p)


def _scorer(scene: Scene, names, halves, weight, film, cfg: FitConfig) -> Scorer:
    angles = light_angles(scene, names)
    return Scorer(tuple(names), halves.a, halves.b, np.asarray(halves.spp), tuple(halves.stopped),
                  build_coverage(scene, COVERAGE_SUPERSAMPLE), film, weight,
                  tuple(direction_class(a) for a in angles), angles, cfg.tile, cfg.ppd,
                  b=cfg.bootstrap, seed=cfg.seed, settings=dict(halves.settings))


#: the name prefix of :func:`training_directions`' lights
TRAIN_DIRECTION_PREFIX = "train_dir"


def training_directions(scene: Scene, n: int) -> tuple:
    """``n`` directional lights spread evenly over the sphere (a Fibonacci lattice), for training
    only: each has the irradiance the scene's lights give at the object's centre on average
    (directional: their intensity; point and spot: intensity / distance²), named
    ``train_dir00`` …

    Raises:
        ValueError: a scene light already has such a name.
    """
    from ..scene import Light

    if n <= 0:
        return ()
    taken = [lt.name for lt in scene.lights if lt.name.lower().startswith(TRAIN_DIRECTION_PREFIX)]
    if taken:
        raise FieldError("train_directions", f"the scene's light {taken[0]!r} uses the reserved prefix "
                         f"{TRAIN_DIRECTION_PREFIX!r}; rename it.")
    centre, _ = scene.mesh.bounding_sphere
    irr = []
    for lt in scene.lights:
        i = np.asarray(lt.intensity, np.float64)
        if lt.type == "directional":
            irr.append(i)
        else:
            irr.append(i / max(float(np.sum((np.asarray(lt.position) - np.asarray(centre)) ** 2)), 1e-12))
    e = np.mean(irr, axis=0)
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (3.0 - np.sqrt(5.0)) * k
    r = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    towards = np.stack([r * np.cos(phi), z, r * np.sin(phi)], -1)  # from the object to the light
    return tuple(Light(name=f"{TRAIN_DIRECTION_PREFIX}{i:02d}", type="directional",
                       intensity=tuple(float(x) for x in e),
                       direction=tuple(float(x) for x in -towards[i])) for i in range(n))


def prepare_data(scene: Scene, passes, cfg: FitConfig) -> FitData:
    """Ground truth, passes, folds and scoring references for models needing ``passes``.

    With ``cfg.train_directions`` = N > 0 the data's scene has N more directional lights
    (:func:`training_directions`) whose ground truth (``cfg.train_directions_spp``) joins every
    fold's training lights; they are never held out or scored.

    Raises:
        ValueError: no training or no held-out light, too few lights for the folds, empty mask,
            black ground truth.
    """
    cfg.validate()
    extra = training_directions(scene, cfg.train_directions)
    names = tuple(lt.name for lt in scene.lights)
    if cfg.cross_validated:
        if len(names) < 2:
            raise FieldError("folds", "cross-validation needs at least 2 lights; add lights or use "
                             "--folds 0 with a split.")
        folds = make_folds(names, light_angles(scene, names), len(names) if cfg.folds == "loo" else cfg.folds)
        fit_lights, scored = names, names
    else:
        train = tuple(lt.name for lt in scene.train_lights)
        held = tuple(lt.name for lt in scene.heldout_lights)
        if not held:
            raise FieldError("split", "no held-out light is left; scores must be on lights the fit did "
                             "not see. Add lights or set split.heldout / split.heldout_every.")
        if not train:
            raise FieldError("split", "every light is held out; leave at least one for training.")
        folds, fit_lights, scored = ((train, held),), train, held
    if extra:
        extra_names = tuple(lt.name for lt in extra)
        scene = scene.with_lights(scene.lights + extra, heldout=scene.heldout)
        folds = tuple((tr + extra_names, he) for tr, he in folds)
    inputs = build_inputs(scene, passes, cfg.passes)
    weight, film = _alignment(scene, inputs)
    t0 = time.perf_counter()
    train = render_halves(scene, fit_lights, spp=cfg.spp, seed=cfg.truth_seed,
                          pass_spp=training_pass_spp(scene, cfg), desc="ground truth (two halves)")
    if extra:
        more = render_halves(scene, extra_names, spp=cfg.train_directions_spp, seed=cfg.truth_seed,
                             pass_spp=training_pass_spp(scene, replace(cfg, spp=cfg.train_directions_spp)),
                             desc="training directions (two halves)")
        train = replace(train, a=np.concatenate([train.a, more.a]), b=np.concatenate([train.b, more.b]),
                        spp=np.concatenate([np.asarray(train.spp), np.asarray(more.spp)]))
        fit_lights = fit_lights + extra_names
    first = min(cfg.min_score_spp, cfg.score_spp) if cfg.adaptive else cfg.score_spp
    halves = render_halves(scene, scored, spp=first, seed=defaults.SCORE_SEED,
                           pass_spp=scoring_pass_spp(scene, cfg),
                           desc="scoring reference")
    truth_seconds = time.perf_counter() - t0
    targets = (0.5 * (train.a + train.b)).astype(np.float32)
    return FitData(scene=scene, inputs=inputs, fit_lights=fit_lights, targets=targets,
                   folds=folds, scorer=_scorer(scene, scored, halves, weight, film, cfg),
                   weight=weight, film=film, exposure=exposure_of(targets, weight),
                   prior=measured_prior(scene, inputs), truth_seconds=truth_seconds,
                   train_spp=int(np.min(train.spp)), halves=(train.a, train.b),
                   exposures=light_exposures(targets, weight, (train.a, train.b)))


def training_pass_spp(scene: Scene, cfg: FitConfig) -> int:
    """Samples per pass of the training renders: ``cfg.pass_spp``, else the truth layer's default
    for the resolution, halved until two passes (one per half) fit in ``cfg.spp``."""
    return _pass_spp_within(scene, cfg, cfg.spp)


def scoring_pass_spp(scene: Scene, cfg: FitConfig) -> int:
    """Samples per pass of the scoring references: as :func:`training_pass_spp`, within
    ``cfg.score_spp`` (the fixed count, or the adaptive cap), so that ``--score-spp 64`` renders
    64 spp, not two default passes of 256."""
    return _pass_spp_within(scene, cfg, cfg.score_spp)


def _pass_spp_within(scene: Scene, cfg: FitConfig, spp: int) -> int:
    from ..truth.settings import default_pass_spp

    p = cfg.pass_spp or default_pass_spp(scene)
    while p > 1 and 2 * p > spp:
        p //= 2
    return int(p)


def synthetic_data(scene: Scene, model: Model, params: dict, cfg: FitConfig, passes=()) -> FitData:
    """A :class:`FitData` whose "ground truth" is ``model`` itself at ``params`` (no Mitsuba render;
    both halves equal the image): fitting it back from another start must recover ``params`` — a
    test of the gradients, the transforms and the optimiser, and of whether the parameters are
    identifiable. Uses the scene's split."""
    from ..truth.render import Halves

    train = tuple(lt.name for lt in scene.train_lights)
    held = tuple(lt.name for lt in scene.heldout_lights)
    if not held or not train:
        raise FieldError("split", "synthetic data needs training and held-out lights.")
    inputs = build_inputs(scene, model.passes | frozenset(passes), cfg.passes)
    images = np.asarray(jitted(model)(params, inputs.buffers, inputs.lights))
    idx = {n: i for i, n in enumerate(inputs.light_names)}
    own = score_mask(inputs)
    weight, film = own.astype(np.float32), (own > 0).astype(np.float32)
    targets = images[[idx[n] for n in train]]
    ref = images[[idx[n] for n in held]]
    n = len(held)
    halves = Halves(ref, ref, own, held, np.full(n, 2), np.full(n, 2), 1, 0, np.zeros(n),
                    np.zeros(n), np.array(["synthetic"] * n, object), settings={"synthetic": True})
    angles = light_angles(scene, held)
    scorer = Scorer(held, ref, ref, halves.spp, tuple(halves.stopped), own, film, weight,
                    tuple(direction_class(a) for a in angles), angles, cfg.tile, cfg.ppd,
                    b=cfg.bootstrap, seed=cfg.seed)
    return FitData(scene=scene, inputs=inputs, fit_lights=train, targets=targets,
                   folds=((train, held),), scorer=scorer, weight=weight, film=film,
                   exposure=exposure_of(targets, weight), prior=prior_from_scene(scene),
                   rendered=False)


@lru_cache(maxsize=64)
def jitted(model: Model):
    """The model's jitted every-light renderer (``render_lights``), compiled once per model
    structure and shape (models hash by their terms' kinds and options)."""
    return jax.jit(model.render_lights)


@lru_cache(maxsize=64)
def jitted_one(model: Model):
    """The model's jitted one-light renderer (``__call__``), cached like :func:`jitted`."""
    return jax.jit(model.__call__)


def forward_ms(model: Model, params, inputs: SceneInputs, repeats: int = 5) -> float:
    """Median wall time (ms) of one jitted single-light forward render, after warm-up."""
    light = jax.tree.map(lambda x: x[0], inputs.lights)
    fn = jitted_one(model)
    fn(params, inputs.buffers, light).block_until_ready()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(params, inputs.buffers, light).block_until_ready()
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times))


def render_named(model, params, inputs: SceneInputs, names) -> np.ndarray:
    """[len(names), H, W, 3] images; every light is rendered by one compiled call (the same
    program serves held-out, training and restart scoring), then the named ones are taken."""
    images = np.asarray(jitted(model)(params, inputs.buffers, inputs.lights))
    return images[[inputs.light_names.index(n) for n in names]]


def heldout_images(models, fold_params, folds, inputs: SceneInputs, scored, shape) -> np.ndarray:
    """``shape`` [len(scored), H, W, 3]: each light of ``scored`` rendered with the model and
    parameters of the fold that held it out (``folds``: (train, held) pairs; ``models``: one
    model, or one per fold; ``fold_params`` in the folds' order)."""
    models = models if isinstance(models, list | tuple) else [models] * len(folds)
    images = np.zeros(shape, np.float32)
    for (_, held), model, p in zip(folds, models, fold_params, strict=True):
        for name, img in zip(held, render_named(model, p, inputs, held), strict=True):
            images[scored.index(name)] = img
    return images


@dataclass(frozen=True)
class Start:
    """One start of a fit: a label (``init``, ``parent <model>``, ``random k``, ``given k``) and
    its parameters (constrained values)."""

    label: str
    params: dict


@dataclass(frozen=True)
class ParentFit:
    """A parent's fitted parameters on ``data``'s folds (and on all lights once asked): what a
    child's nested start needs, without the parent's scores (fitted by :func:`fit_folds`)."""

    fold_params: list
    params: dict | None = None


def _parent_fit(model: Model, data: FitData, cfg: FitConfig, memo: dict, final: bool):
    """(the parent model, its :class:`ParentFit` on ``data``'s folds, and on all lights when
    ``final``), fitted once per memo; (None, None) for a root or without ``cfg.nest``."""
    from ..render.nesting import NestError, nest_plan
    from ..render.registry import parent_model

    if not cfg.nest:
        return None, None
    parent = parent_model(model, data.prior)
    if parent is None:
        return None, None
    try:
        nest_plan(model, parent)
    except NestError:
        return None, None
    pcfg = _parent_config(cfg)
    label = f"{parent.name} (parent of {model.name})"
    folds = memo.get(("folds", parent.key, pcfg))
    if folds is None:
        folds = fit_folds(parent, data, pcfg, memo=memo, desc=label)[0]
    params = memo.get(("final", parent.key, pcfg))
    if final and params is None:
        params = _final_fit(parent, data, pcfg, memo, None, label)[1]
    return parent, ParentFit(list(folds), params)


def _parent_config(cfg: FitConfig) -> FitConfig:
    """A parent is fitted like its child, without random restarts or chosen penalty weights."""
    return replace(cfg, restarts=0, regularise="fixed")


def _starts(model: Model, data: FitData, cfg: FitConfig, init: dict | None, parent=None,
            parent_params: dict | None = None, given=()) -> list[Start]:
    from ..render.nesting import nest_params

    starts = [Start("init", init if init is not None else model.init(data.prior))]
    if parent is not None and parent_params is not None:
        starts.append(Start(f"parent {parent.name}", nest_params(model, parent, parent_params, data.prior)))
    key = jax.random.PRNGKey(cfg.seed)
    for i, k in enumerate(jax.random.split(key, cfg.restarts) if cfg.restarts else []):
        starts.append(Start(f"random {i + 1}", model.random_init(k, data.prior)))
    starts += [Start(f"given {i + 1}", p) for i, p in enumerate(given)]
    return starts


#: two starts' fits whose training losses differ by at most this share of the sum of squares
#: are the same optimum (no inner validation between them)
SAME_OPTIMUM = 1e-3


def choose_start(model: Model, data: FitData, cfg: FitConfig, lights, starts: list[Start],
                 results: list, desc: str = "fit", memo: dict | None = None) -> tuple[int, dict]:
    """(index of the chosen start's fit, a JSON-able report).

    Only fits whose training loss is at most the best *start's* training loss are eligible (a fit
    never ends above its best start). Eligible fits within :data:`SAME_OPTIMUM` of each other
    are one optimum (the lowest loss represents it). Between distinct optima the choice is by
    **inner validation**: each optimum's start is fitted again on inner folds of ``lights``
    (:func:`~difftrans.fit.folds.make_folds`, at most 3) and its loss on each fold's other
    lights summed; the lowest wins. With one training light, by training loss.
    """
    from .folds import make_folds
    from .scoring import light_angles

    res = [r for r, _ in results]
    start_losses = np.asarray([r.start_loss for r in res], float)
    final = np.asarray([r.best_loss if np.isfinite(r.best_loss) else np.inf for r in res], float)
    report = {"starts": [s.label for s in starts], "start_losses": start_losses.tolist(),
              "final_losses": final.tolist(), "method": "training loss"}
    finite0 = start_losses[np.isfinite(start_losses)]
    bar = float(finite0.min()) if finite0.size else np.inf
    scale = max(abs(float(np.min(final))), 1e-30) if np.isfinite(final).any() else 1.0
    eligible = [i for i in range(len(res)) if final[i] <= bar + 1e-6 * scale]
    if not eligible:
        eligible = [int(np.argmin(final))]
    # one representative per optimum (the lowest loss of those within SAME_OPTIMUM of it)
    reps: list[int] = []
    for i in sorted(eligible, key=lambda j: final[j]):
        ss = float(_sum_of_squares_value(res[i]))
        if not any(abs(final[i] - final[j]) <= SAME_OPTIMUM * max(ss, 1e-30) for j in reps):
            reps.append(i)
    lights = tuple(lights)
    if len(reps) == 1 or len(lights) < 2:
        chosen = reps[0]
        report.update(chosen=starts[chosen].label, eligible=[starts[i].label for i in eligible])
        return chosen, report
    inner = make_folds(lights, light_angles(data.scene, lights), min(3, len(lights)))
    val = {}
    for i in reps:
        total = 0.0
        for j, (tr, va) in enumerate(inner):
            _, p = run_fit(model, data, cfg, tr, starts[i].params,
                           desc=f"{desc} inner {j + 1}/{len(inner)} ({starts[i].label})", memo=memo)
            total += loss_at(model, data, cfg, va, p)
        val[i] = total
    chosen = min(val, key=val.get)
    report.update(method="inner validation", chosen=starts[chosen].label,
                  eligible=[starts[i].label for i in eligible],
                  validation_losses={starts[i].label: v for i, v in val.items()},
                  inner_folds=[[list(a), list(b)] for a, b in inner])
    return chosen, report


def _sum_of_squares_value(res) -> float:
    """The sum of squares behind a result's best loss (its first-recorded scale): the loss plus
    the constant offset, estimated as |best loss| when no offset is recorded."""
    return abs(res.best_loss) + float(res.extra.get("offset", 0.0))


def _fit_fold(model: Model, data: FitData, cfg: FitConfig, lights, starts: list[Start], desc: str,
              memo: dict | None = None):
    """(chosen FitResult, its params, every start's (result, params)) for one fold."""
    results = [run_fit(model, data, cfg, lights, s.params,
                       desc + (f" ({s.label})" if len(starts) > 1 else ""), memo=memo) for s in starts]
    offset = batch_offset(data, cfg.loss, lights)
    for r, _ in results:
        r.extra.setdefault("offset", offset)
    i, report = choose_start(model, data, cfg, lights, starts, results, desc, memo)
    res, params = results[i]
    res.extra["starts"] = report
    return res, params, results


def fit_model(model: Model, data: FitData, cfg: FitConfig, *, desc: str | None = None,
              final: bool = True, init: dict | None = None, starts=None,
              parents: dict | None = None, score: bool = True) -> ModelFit:
    """Fit ``model`` on every fold of ``data`` and score its held-out images.

    Args:
        final: also fit on all of ``data.fit_lights`` (the exported parameters) when there are
            folds; False saves that fit (e.g. for ``auto`` candidates that are not chosen).
        init: the physical start replaced by these parameters.
        starts: per fold, a list of further starting parameters (e.g. the oracle's: the
            cross-validated fit of the light's own fold).
        parents: a memo of fits shared by the fits on this ``data`` (the parent models' fits are
            reused from it, and this fit is stored in it); None: ``data.memo``.
        score: False leaves ``scores`` None and ``forward_ms`` NaN (a caller that scores and
            times the fit on another view).
    """
    cfg.validate()
    missing = model.passes - data.inputs.passes
    if missing:
        raise ValueError(f"model {model.name} needs passes {sorted(missing)} that were not built.")
    memo = data.memo if parents is None else parents
    label = desc or model.name
    t0 = time.perf_counter()
    fold_params, fold_results, per_start, losses, chosen, st, parent = fit_folds(
        model, data, cfg, init=init, starts=starts, memo=memo, desc=label)
    n_starts = len(st)
    fold_models = [chosen.get(f"fold {f + 1}", (model,))[0] for f in range(len(data.folds))]
    images = heldout_images(fold_models, fold_params, data.folds, data.inputs, data.scorer.lights,
                            data.scorer.r1.shape)
    chosen = {k: v[1] for k, v in chosen.items()}
    split = len(data.folds) == 1
    params = fold_params[0] if split else None
    fit_seconds = time.perf_counter() - t0
    shown = params if params is not None else fold_params[0]
    fit = ModelFit(model=model, params=params, result=fold_results[0], heldout_images=images,
                   scores=data.scorer.score(images) if score else None,
                   train_mean=_train_mean(model, params, data) if split else {},
                   fit_seconds=fit_seconds,
                   forward_ms=forward_ms(model, shown, data.inputs) if score else float("nan"),
                   n_params=count_params(shown), fold_params=fold_params, fold_results=fold_results,
                   restarts=_restart_spread(model, per_start, losses, data, [x.label for x in st])
                   if cfg.restarts else {},
                   regularisation=chosen, n_starts=n_starts,
                   parent=parent.name if parent is not None else None)
    return fit_final(fit, data, cfg, desc=label, init=init, parents=memo) if final else fit


def fit_folds(model: Model, data: FitData, cfg: FitConfig, *, init: dict | None = None, starts=None,
              memo: dict | None = None, desc: str | None = None):
    """The fold fits of :func:`fit_model` without rendering or scoring: (fold params, fold
    results, per fold every start's params, per fold every start's best loss, per fold the
    chosen penalty weights {"fold k": (model, report)}, the starts of the last fold, the parent).
    With the parents' settings (:func:`_parent_config`) the fold params are kept in ``memo``
    for the models that nest this one."""
    memo = data.memo if memo is None else memo
    label = desc or model.name
    parent, pfit = _parent_fit(model, data, cfg, memo, final=False)
    fold_params, fold_results, per_start, losses, chosen = [], [], [], [], {}
    st: list[Start] = []
    for f, (train, _) in enumerate(data.folds):
        fold_model = model
        if _regularised(model, cfg):
            fold_model, report = _choose(model, data, cfg, train, init, label, memo)
            chosen[f"fold {f + 1}"] = (fold_model, report)
        st = _starts(model, data, cfg, init, parent, pfit.fold_params[f] if pfit else None,
                     starts[f] if starts is not None else ())
        res, params, results = _fit_fold(fold_model, data, cfg, train, st,
                                         f"{label} fold {f + 1}/{len(data.folds)}"
                                         if len(data.folds) > 1 else label, memo)
        fold_params.append(params)
        fold_results.append(res)
        per_start.append([p for _, p in results])
        losses.append([r.best_loss for r, _ in results])
    if cfg == _parent_config(cfg) and init is None and starts is None:
        memo[("folds", model.key, cfg)] = fold_params
    return fold_params, fold_results, per_start, losses, chosen, st, parent


def _final_fit(model: Model, data: FitData, cfg: FitConfig, memo: dict, init, label: str):
    """(the model with its chosen penalty weights, params, result, the weights' report or None)
    of the fit on all of ``data.fit_lights``; kept in ``memo`` with the parents' settings."""
    parent, pfit = _parent_fit(model, data, cfg, memo, final=True)
    report = None
    fitted = model
    if _regularised(model, cfg):
        fitted, report = _choose(model, data, cfg, data.fit_lights, init, label, memo)
    st = _starts(model, data, cfg, init, parent, pfit.params if pfit else None)
    result, params, _ = _fit_fold(fitted, data, cfg, data.fit_lights, st, f"{label} (all lights)", memo)
    if cfg == _parent_config(cfg) and init is None:
        memo[("final", model.key, cfg)] = params
    return fitted, params, result, report


def _regularised(model: Model, cfg: FitConfig) -> bool:
    return cfg.regularise == "cv" and any(t.penalty is not None for t in model.terms)


def _choose(model: Model, data: FitData, cfg: FitConfig, lights, init, label: str, memo=None):
    """(the model with penalty weights chosen on ``lights`` only, the choice's report)."""
    from .regularisation import choose_weights

    choice = choose_weights(model, data, cfg, lights=tuple(lights), init=init,
                            desc=f"{label} weights", memo=memo)
    return choice.apply(model), choice.report()


def fit_final(fit: ModelFit, data: FitData, cfg: FitConfig, *, desc: str | None = None,
              init: dict | None = None, parents: dict | None = None) -> ModelFit:
    """A fold-only fit (``fit_model(..., final=False)``) completed with the fit on all lights (its
    exported parameters; its starts include the parent's fit on all lights); the folds and their
    scores are kept."""
    if fit.params is not None:
        return fit
    memo = data.memo if parents is None else parents
    t0 = time.perf_counter()
    reg = dict(fit.regularisation)
    model, params, result, report = _final_fit(fit.model, data, cfg, memo, init, desc or fit.model.name)
    if report is not None:
        reg["final"] = report
    return replace(fit, model=model, params=params, result=result,
                   train_mean=_train_mean(model, params, data), regularisation=reg,
                   fit_seconds=fit.fit_seconds + (time.perf_counter() - t0))


def _train_mean(model: Model, params, data: FitData) -> dict:
    """Plain metrics of the fit on its training lights, against the (noisy) training renders."""
    from .. import metrics

    imgs = render_named(model, params, data.inputs, data.fit_lights) * data.film[None, ..., None]
    rows = [metrics.score(m, t, data.weight) for m, t in zip(imgs, data.targets, strict=True)]
    return {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}


def _restart_spread(model: Model, per_start: list[list], best_losses: list[list], data: FitData,
                    labels: list[str]) -> dict:
    """Spread over the random restarts (the starts labelled ``random k``) of the held-out plain
    ΔE00 (each restart's fold fits together) and of every parameter (first fold)."""
    randoms = [i for i, lab in enumerate(labels) if lab.startswith("random")]
    errs, flat, finals = [], [], []
    for s in randoms:
        images = heldout_images(model, [fold[s] for fold in per_start], data.folds, data.inputs,
                                data.scorer.lights, data.scorer.r1.shape)
        errs.append(data.scorer.score(images).plain_mean["delta_e00_mean"])
        flat.append(flatten_params(per_start[0][s]))
        finals.append(float(sum(losses[s] for losses in best_losses)))
    errs = np.asarray(errs)
    spread = {}
    for name in flat[0]:
        vals = np.asarray([f[name] for f in flat], float)
        spread[name] = {"mean": vals.mean(0).tolist(), "std": vals.std(0).tolist(),
                        "min": vals.min(0).tolist(), "max": vals.max(0).tolist()}
    return {"count": len(randoms), "heldout_delta_e00": errs.tolist(),
            "heldout_delta_e00_std": float(errs.std()), "heldout_delta_e00_min": float(errs.min()),
            "heldout_delta_e00_max": float(errs.max()),
            "final_losses": finals,  # per restart: its best training loss, summed over the folds
            "params": spread}


def rescore(fit: ModelFit, scorer: Scorer) -> ModelFit:
    """The same fit scored against another (e.g. longer) reference."""
    return replace(fit, scores=scorer.score(fit.heldout_images))


def refine_references(data: FitData, focus: list[ModelFit], lambert: ModelFit,
                      cfg: FitConfig) -> FitData:
    """Extend the scoring references progressively until, per light, the look score's interval
    half-width of the ``focus`` fits reaches ``cfg.target`` (``rule``), stops shrinking by more
    than 10 % per round (``spread``: what is left is the error's spread over the surface, which more
    samples do not reduce), or ``cfg.score_spp`` (``cap``). Returns the data with the new
    references; rescore fits with :func:`rescore`."""
    if not cfg.adaptive or not data.rendered:
        return data
    sc = data.scorer
    last: dict[int, float] = {}
    spread: set[int] = set()

    def stop(h):
        s2 = sc.with_references(h.a, h.b, h.spp, h.stopped)
        lam = s2.score(lambert.heldout_images)
        widths = np.zeros(len(sc.lights))
        for f in focus:
            look = s2.look(s2.score(f.heldout_images), lam)
            widths = np.maximum(widths, [iv.half_width for iv in look.per_light])
        verdict = []
        for i, w in enumerate(widths):
            prev = last.get(i)
            stalled = prev is not None and np.isfinite(w) and w > 0.9 * prev
            if stalled and not (np.isfinite(w) and w <= cfg.target):
                spread.add(i)
            last[i] = float(w) if np.isfinite(w) else np.inf
            verdict.append(bool((np.isfinite(w) and w <= cfg.target) or stalled))
        return verdict

    t0 = time.perf_counter()
    h = render_progressive(data.scene, sc.lights, stop=stop, max_spp=cfg.score_spp,
                           min_spp=min(cfg.min_score_spp, cfg.score_spp), seed=defaults.SCORE_SEED,
                           pass_spp=scoring_pass_spp(data.scene, cfg),
                           desc="scoring reference (adaptive)")
    stopped = ["spread" if i in spread and s == "rule" else str(s) for i, s in enumerate(h.stopped)]
    new = sc.with_references(h.a, h.b, h.spp, stopped)
    return replace(data, scorer=new, truth_seconds=data.truth_seconds + (time.perf_counter() - t0))
