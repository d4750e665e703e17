"""The input ceiling: how well *any* per-pixel shader built from the available passes could do.

A trick is a function of a few per-pixel inputs (n·l, thickness from a depth map, curvature,
irradiance blurred in texture or screen space, …). Fitting the richest such function we can — a
small MLP over the union of the tricks' inputs — on the training lights and scoring it on the
held-out ones (the same folds, references and scorer as the tricks) bounds what a trick using
those inputs can reach: if the regressor stays below a look of 0.9 on a case, no trick reading
those inputs reaches 90 % there (up to the regressor's own capacity and the fit's noise).

The regressor's form follows a shader's structure, so that it generalises across lights the way
shading does (radiance is linear in the light):

    L_c(x) = Σ_k softplus(MLP(g(x)))_{k,c} · R_{k,c}(x) / π

with ``R_k`` *radiance-like bases* (RGB, scale with the light) and ``g`` unitless *geometric*
features (plus the ratios R_k / R_0). Object scenes (:func:`object_features`): bases E (the
light's irradiance at the point, unshadowed, unclamped), E·max(n·l, 0)·V (V: the shadow map's
2×2 PCF), that lit irradiance blurred in texture space (stretch-corrected Gaussians in mm,
:func:`difftrans.render.tsd.blur_texture`) and in screen space (Gaussians in mm at the pixel's
depth, normalised by the blurred mask); geometric features n·l, v·l, n·v, V, depth-map thickness
and view-ray thickness over the prior's thickness scale, curvature × radius, local thickness τ.
Fog scenes (:func:`fog_features`): bases L0 (the backdrop) and E at the middle of the fog
segment; geometric features the view thickness, v·l and whether the ray meets the fog.

**Stacking.** The bases also take the images of the case's best cross-validated tricks
(:class:`Stacked`, ``StudyConfig.stack`` of them, each fold with the parameters that fold fitted),
and the network starts from the best one alone (coefficient π on its basis, every other basis
at softplus(−8)). The regressor can then draw each of those tricks exactly, so it is a superset
of them and of every blend of them with the passes; without this it was below the best trick in
every case of the medium sweep (per-pixel features miss what a fitted trick encodes, e.g. the
lut's table over n·l and thickness learnt from all training lights at once) and bounded
nothing. Training still moves only by the training lights' loss, so it can overfit them and end
below its start on held-out lights; the report says where.

The network is small on purpose: measured on skin_sphere/skin1 at 128² (its 9 lights, 4 folds), 32
or 64 units per layer, or fewer steps, fit the training lights and extrapolate badly to a held-out
back light (look 0.66–0.70, below the best trick's 0.79), while 3 × 16 units and 3000 steps reach
0.85; inputs are also clamped to their training range, as a texture lookup clamps. Those settings
were chosen on that case's held-out lights, which can only make the ceiling more optimistic — the
safe direction for a bound. Where the regressor still falls below the best trick it bounds nothing
(:func:`difftrans.study.report.moonshot` says so).

Conventions: features are NumPy ``[L, H, W, ·]`` float32 at the film resolution (supersampled
buffers are box-filtered), bases in the scene's radiance units, lengths in mm. Training uses the
fit's ``log`` loss (:func:`difftrans.fit.losses.image_loss`) on a fixed random subset of the
training pixels, Adam (optax), a fixed seed: deterministic.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError

__all__ = ["CEILING_PASSES", "Features", "object_features", "fog_features", "scene_features",
           "RegressorConfig", "fit_regressor", "predict", "cross_validated_images", "Stacked",
           "with_bases", "TreesConfig", "trees_cross_validated_images"]

#: passes the object features read (built once with the candidates' passes)
CEILING_PASSES = frozenset({"screen", "curvature", "depth_map", "shadow_map", "uv", "local_thickness",
                            "view_thickness"})
#: texture-space and screen-space blur widths (Gaussian σ, mm)
UV_SIGMAS_MM = (0.5, 1.0, 2.0, 4.0, 8.0)
SCREEN_SIGMAS_MM = (0.5, 1.0, 2.0, 4.0, 8.0)


@dataclass
class Features:
    """Per-light, per-pixel inputs of the regressor.

    Attributes:
        bases: [L, H, W, K, 3] radiance-like bases (scale with the light).
        geometry: [L, H, W, F] unitless features.
        names: (K base names, F feature names).
        mask: [H, W] the film pixels the features cover.
    """

    bases: np.ndarray
    geometry: np.ndarray
    names: tuple
    mask: np.ndarray

    def inputs(self) -> np.ndarray:
        """[L, H, W, F + K − 1] the MLP's inputs: geometry and log(1 + R_k / R_0) for k ≥ 1."""
        r0 = np.maximum(self.bases[..., :1, :].mean(-1), 1e-12)
        ratios = np.log1p(np.maximum(self.bases[..., 1:, :].mean(-1), 0.0) / r0)
        return np.concatenate([self.geometry, ratios], axis=-1).astype(np.float32)


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _resolve(x, k: int) -> np.ndarray:
    """Box-filter a supersampled [..., Hk, Wk, C] array to [..., H, W, C]."""
    x = np.asarray(x, np.float32)
    if k == 1:
        return x
    h, w = x.shape[-3] // k, x.shape[-2] // k
    return x.reshape(x.shape[:-3] + (h, k, w, k, x.shape[-1])).mean(axis=(-4, -2))


def _screen_blur(img: np.ndarray, mask: np.ndarray, sigma_px: float) -> np.ndarray:
    """Normalised Gaussian blur of [H, W, C] over the mask (the silhouette does not darken)."""
    from scipy.ndimage import gaussian_filter

    if sigma_px < 0.3:
        return img
    num = np.stack([gaussian_filter(img[..., c] * mask, sigma_px, mode="constant")
                    for c in range(img.shape[-1])], -1)
    den = gaussian_filter(mask.astype(np.float64), sigma_px, mode="constant")[..., None]
    return np.where(den > 1e-4, num / np.maximum(den, 1e-4), 0.0) * mask[..., None]


def object_features(inputs, prior) -> Features:
    """The object scene's features (see the module docstring); ``inputs`` must hold
    :data:`CEILING_PASSES` (view_thickness is optional)."""
    from ..render.lights import incident
    from ..render.sampling import bilinear, uv_to_texel
    from ..render.shadowmap import depth_thickness, shadow_visibility
    from ..render.tsd import GaussTSD, blur_texture, prepare_blur, texel_irradiance

    missing = (CEILING_PASSES - {"view_thickness"}) - inputs.passes
    if missing:
        raise FieldError("passes", f"the input ceiling needs {sorted(missing)}; build them with the "
                         "candidates' passes.")
    b = inputs.buffers
    s, uvm = b.screen, b.uv
    k = int(s.supersample)
    n = uvm.mask.shape[0]
    preps = [prepare_blur(GaussTSD(jnp.ones(3), jnp.full(3, sg, jnp.float32), jnp.zeros(3)), "gauss",
                          uvm, stretch=True, edge="dilate") for sg in UV_SIGMAS_MM]
    scale = float(prior.thickness_scale)
    view_t = (b.view_thickness.thickness * b.view_thickness.valid if b.view_thickness is not None
              else jnp.zeros_like(s.mask))

    def per_light(light):
        wi, e, _ = incident(light.light, s.position)
        nl = _dot(s.normal, wi)
        vis = shadow_visibility(light.shadow_map, s.position, 0.1, normal=s.normal)
        lit = e * jnp.maximum(nl, 0.0)[..., None] * vis[..., None]
        tex = texel_irradiance(uvm, light, True, 0.1)
        xy = uv_to_texel(s.uv, n, n)
        blurred = [bilinear(blur_texture(tex, uvm, p), xy, mode="clamp") for p in preps]
        t_map = depth_thickness(light.depth_map, s.position)
        geo = jnp.stack([nl, _dot(s.view, wi), _dot(s.normal, s.view), vis, t_map / scale,
                         view_t / scale, s.curvature * prior.radius, s.local_thickness], -1)
        return jnp.stack([e, lit] + blurred, -2), geo

    bases, geo = jax.jit(jax.vmap(per_light))(inputs.lights)
    m = np.asarray(s.mask, np.float32)
    bases = np.asarray(bases) * m[None, ..., None, None]
    geo = np.asarray(geo) * m[None, ..., None]
    l, hk, wk = bases.shape[:3]
    bases = _resolve(bases.reshape(l, hk, wk, -1), k).reshape(l, hk // k, wk // k, -1, 3)
    geo = _resolve(geo, k)
    mask = _resolve(m[..., None], k)[..., 0]
    # screen-space blurs of the lit irradiance, σ in mm at each image's median object depth
    depth = _resolve(np.asarray(s.distance)[..., None], k)[..., 0]
    z = float(np.median(depth[mask > 0])) if (mask > 0).any() else 1.0
    px_per_mm = float(np.asarray(s.focal)) / k / z if s.focal is not None else 1.0
    screen = np.stack([np.stack([_screen_blur(bases[i, :, :, 1], mask, sg * px_per_mm)
                                 for sg in SCREEN_SIGMAS_MM], -2) for i in range(l)])
    bases = np.concatenate([bases, screen.astype(np.float32)], axis=-2)
    names = (("E", "E·max(n·l,0)·V") + tuple(f"uv blur {sg:g} mm" for sg in UV_SIGMAS_MM)
             + tuple(f"screen blur {sg:g} mm" for sg in SCREEN_SIGMAS_MM),
             ("n·l", "v·l", "n·v", "shadow V", "depth-map thickness", "view thickness",
              "curvature × radius", "local thickness"))
    return Features(bases.astype(np.float32), geo.astype(np.float32), names, mask)


def fog_features(inputs, prior) -> Features:
    """The fog scene's features: bases L0 and E at the fog segment's middle; geometry t / scale,
    v·l and the fog indicator."""
    from ..render.lights import incident

    b = inputs.buffers
    s, vt = b.screen, b.view_thickness
    k = int(s.supersample)
    scale = float(prior.thickness_scale)
    t = vt.thickness * vt.valid

    def per_light(light):
        mid = s.position - s.view * (0.5 * t[..., None])
        wi, e, _ = incident(light.light, mid)
        fog = ((s.mask > 0) & (t > 0)).astype(jnp.float32)
        geo = jnp.stack([t / scale, _dot(s.view, wi), fog], -1)
        return jnp.stack([light.backdrop, e * fog[..., None]], -2), geo

    bases, geo = jax.jit(jax.vmap(per_light))(inputs.lights)
    l, hk, wk = np.asarray(bases).shape[:3]
    bases = _resolve(np.asarray(bases).reshape(l, hk, wk, -1), k).reshape(l, hk // k, wk // k, -1, 3)
    mask = _resolve(np.ones(np.asarray(s.mask).shape + (1,), np.float32), k)[..., 0]
    return Features(bases, _resolve(geo, k), (("L0", "E mid"), ("view thickness", "v·l", "fog")),
                    mask)


def scene_features(scene, inputs, prior) -> Features:
    """:func:`fog_features` for a fog scene, else :func:`object_features`."""
    return fog_features(inputs, prior) if scene.kind == "fog" else object_features(inputs, prior)


# ---- the regressor ---------------------------------------------------------------------------

@dataclass(frozen=True)
class RegressorConfig:
    """The MLP and its training: ``hidden`` units per layer, ``layers`` hidden layers, Adam
    ``steps`` at learning rate ``lr`` on ``pixels`` random training pixels (all when fewer)."""

    hidden: int = 16
    layers: int = 3
    steps: int = 3000
    lr: float = 1e-2
    pixels: int = 20000
    seed: int = 0
    checkpoints: int = 6  # evenly spaced training lengths the inner validation chooses among
    inner: bool = True    # choose the training length on training lights held out of the fold's fit


def _init(key, n_in: int, n_out: int, cfg: RegressorConfig, start_basis: int | None = None):
    sizes = [n_in] + [cfg.hidden] * cfg.layers + [n_out]
    params = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        key, sub = jax.random.split(key)
        params.append((jax.random.normal(sub, (a, b)) * np.sqrt(1.0 / a), jnp.zeros(b)))
    w, _ = params[-1]
    if start_basis is None:  # start near "a little of each basis": softplus(−2) ≈ 0.13
        bias = jnp.full(n_out, -2.0)
        w = w * 0.1
    else:  # start at that basis alone (coefficient π: exactly the stacked trick's own image)
        bias = jnp.full((n_out // 3, 3), -8.0).at[start_basis].set(float(np.log(np.expm1(np.pi))))
        bias, w = bias.reshape(-1), jnp.zeros_like(w)
    params[-1] = (w, bias)
    return params


def _apply(params, x, bases, stats):
    mu, sd, lo, hi = stats
    h = (jnp.clip(x, lo, hi) - mu) / sd  # clamped to the training range, as a texture lookup clamps
    for w, b in params[:-1]:
        h = jax.nn.gelu(h @ w + b)
    w, b = params[-1]
    coef = jax.nn.softplus(h @ w + b).reshape(x.shape[:-1] + bases.shape[-2:])
    return jnp.sum(coef * bases, axis=-2) / jnp.pi


@lru_cache(maxsize=8)
def _trainer(cfg: RegressorConfig, loss: str):
    import optax

    n_ck = max(1, int(cfg.checkpoints))
    seg = -(-int(cfg.steps) // n_ck)  # steps per checkpoint (the run is n_ck · seg steps)
    opt = optax.adam(optax.cosine_decay_schedule(cfg.lr, seg * n_ck))

    def objective(params, x, bases, target, weight, exposure, stats):
        return _encoded_mse(_apply(params, x, bases, stats), target, weight[:, None], exposure, loss)

    @jax.jit
    def run(params, x, bases, target, weight, exposure, stats):
        state = opt.init(params)

        def step(carry, _):
            p, s = carry
            v, g = jax.value_and_grad(objective)(p, x, bases, target, weight, exposure, stats)
            upd, s = opt.update(g, s, p)
            return (optax.apply_updates(p, upd), s), v

        def segment(carry, _):
            carry, v = jax.lax.scan(step, carry, None, length=seg)
            return carry, (carry[0], v)

        (params, _), (ckpts, losses) = jax.lax.scan(segment, (params, state), None, length=n_ck)
        return params, losses.reshape(-1), ckpts

    return run


def _encoded_mse(pred, target, w, exposure, loss: str):
    """The training objective: weighted mean squared difference of the encoded RGB images
    (``w`` broadcasts against ``pred`` with a trailing axis of 1)."""
    from ..fit.losses import encode

    r = encode(pred, loss, exposure) - encode(target, loss, exposure)
    return jnp.sum(w * r * r) / jnp.maximum(jnp.sum(jnp.broadcast_to(w, r.shape[:-1] + (1,))) * 3.0, 1e-12)


def _loss(params, stats, feats: Features, targets, weight, light_idx, exposure: float, loss: str) -> float:
    """The training objective's value on every weighted pixel of the lights ``light_idx``."""
    pred = jnp.asarray(predict(params, stats, feats, light_idx))
    w = jnp.broadcast_to(jnp.asarray(weight, jnp.float32), pred.shape[:3])[..., None]
    return float(_encoded_mse(pred, jnp.asarray(targets, jnp.float32), w, exposure, loss))


def fit_regressor(feats: Features, targets: np.ndarray, weight: np.ndarray, light_idx,
                  exposure: float, cfg: RegressorConfig = RegressorConfig(), loss: str = "log",
                  start_basis: int | None = None):
    """Train on the lights ``light_idx`` of ``feats`` against ``targets`` [len(light_idx), H, W, 3];
    ``start_basis``: start from that basis alone (a stacked trick), not a little of each.

    Returns:
        (params, stats, losses, path): the MLP, the input standardisation (mean, scale and the
        training range its inputs are clamped to), the loss per step, and the MLP at the start
        and at each of ``cfg.checkpoints`` evenly spaced steps (``path[-1]`` is ``params``).
    """
    x_all = feats.inputs()[list(light_idx)]
    bases = feats.bases[list(light_idx)]
    w = np.broadcast_to(np.asarray(weight, np.float32), x_all.shape[:3])
    sel = np.flatnonzero(w.reshape(-1) > 0)
    if sel.size == 0:
        raise FieldError("weight", "no training pixel to fit the input-ceiling regressor on.")
    rng = np.random.default_rng(cfg.seed)
    if sel.size > cfg.pixels:
        sel = np.sort(rng.choice(sel, cfg.pixels, replace=False))
    x = x_all.reshape(-1, x_all.shape[-1])[sel]
    bb = bases.reshape((-1,) + bases.shape[-2:])[sel]
    y = np.asarray(targets, np.float32).reshape(-1, 3)[sel]
    ww = w.reshape(-1)[sel]
    mu, sd = x.mean(0), x.std(0) + 1e-3
    stats = tuple(jnp.asarray(a) for a in (mu, sd, x.min(0), x.max(0)))
    params = _init(jax.random.PRNGKey(cfg.seed), x.shape[-1], bases.shape[-2] * 3, cfg, start_basis)
    run = _trainer(cfg, loss)
    start = params
    params, losses, ckpts = run(params, jnp.asarray(x), jnp.asarray(bb), jnp.asarray(y), jnp.asarray(ww),
                                jnp.asarray(exposure, jnp.float32), stats)
    path = [start] + [jax.tree_util.tree_map(lambda a, i=i: a[i], ckpts) for i in range(int(cfg.checkpoints))]
    return params, stats, np.asarray(losses), path


def predict(params, stats, feats: Features, light_idx=None) -> np.ndarray:
    """[L, H, W, 3] the regressor's images of the lights ``light_idx`` (default: all)."""
    idx = list(range(feats.bases.shape[0])) if light_idx is None else list(light_idx)
    x = feats.inputs()[idx]
    out = jax.jit(_apply)(params, jnp.asarray(x), jnp.asarray(feats.bases[idx]), stats)
    return np.asarray(out) * feats.mask[None, ..., None]


def with_bases(feats: Features, extra: np.ndarray, names) -> Features:
    """``feats`` with the radiance-like bases ``extra`` [L, H, W, K, 3] appended (named ``names``)."""
    extra = np.asarray(extra, np.float32) * feats.mask[None, ..., None, None]
    return Features(np.concatenate([feats.bases, extra], axis=-2), feats.geometry,
                    (tuple(feats.names[0]) + tuple(names), feats.names[1]), feats.mask)


@dataclass(frozen=True)
class Stacked:
    """A fitted trick whose images join the regressor's bases (stacking): ``render(fold, view)``
    gives [L, H, W, 3] for every light of the view (``"fit"`` or ``"score"``) with the parameters
    that fold fitted on its training lights only, so no held-out light leaks into the bases."""

    name: str
    render: object  # (fold index, "fit" | "score") -> [L, H, W, 3]


def cross_validated_images(train_feats: Features, train_names, targets: np.ndarray, weight,
                           exposure: float, folds, score_feats: Features, score_names,
                           cfg: RegressorConfig = RegressorConfig(),
                           stacked: tuple = (), chosen: list | None = None) -> tuple[np.ndarray, float]:
    """Every scored light predicted by the regressor trained on its fold's training lights.

    Args:
        train_feats / train_names: features of the training view (``targets`` in that order).
        folds: (training lights, held-out lights) pairs, as :attr:`FitData.folds`.
        score_feats / score_names: the scored view's features (may be another resolution).
        stacked: :class:`Stacked` tricks whose fold images are added as bases, fold by fold
            (the regressor can then draw each of them exactly, a constant coefficient π on its
            basis, and is at least as flexible as the best of them); it starts from the first
            (the best trick's image) and training moves away from it only where that lowers the
            training lights' loss.
        chosen: if a list, each fold's chosen checkpoint is appended (0: the start, i: after
            i/``cfg.checkpoints`` of the steps).

    With ``cfg.inner`` (and at least 3 training lights), each fold first trains on two thirds of
    its training lights, keeps the checkpoint (the start included) with the lowest loss on the
    remaining third, then trains on all of them and takes that same checkpoint: early stopping
    that never sees a held-out light. The stacked tricks were fitted on all the fold's training
    lights, so the start looks better on that third than it would held out, which leans the choice
    towards the start (towards the best trick), not towards overfitting.

    Returns:
        ([len(score_names), H, W, 3] images, training seconds).
    """
    import time

    out = np.zeros(score_feats.bases.shape[:3] + (3,), np.float32)
    t0 = time.perf_counter()
    for fi, (train, held) in enumerate(folds):
        tf, sf = train_feats, score_feats
        if stacked:
            names = [t.name for t in stacked]
            tf = with_bases(train_feats, np.stack([t.render(fi, "fit") for t in stacked], -2), names)
            sf = with_bases(score_feats, np.stack([t.render(fi, "score") for t in stacked], -2), names)
        idx = [train_names.index(n) for n in train]
        start = train_feats.bases.shape[-2] if stacked else None  # the best stacked trick
        k = int(cfg.checkpoints)  # the end of training, unless the inner validation stops earlier
        if cfg.inner and len(idx) >= 3:  # the training length, chosen on training lights alone
            val = idx[1::3]
            fit_idx = [i for i in idx if i not in val]
            _, st, _, path = fit_regressor(tf, np.asarray(targets)[fit_idx], weight, fit_idx, exposure,
                                           cfg, start_basis=start)
            k = int(np.argmin([_loss(pp, st, tf, np.asarray(targets)[val], weight, val, exposure, "log")
                               for pp in path]))
        _, stats, _, path = fit_regressor(tf, np.asarray(targets)[idx], weight, idx, exposure, cfg,
                                          start_basis=start)
        params = path[k]
        if chosen is not None:
            chosen.append(k)
        sidx = [score_names.index(n) for n in held]
        out[sidx] = predict(params, stats, sf, sidx)
    return out, time.perf_counter() - t0


# ---- gradient-boosted trees: a learner made for tabular data -----------------------------------

@dataclass(frozen=True)
class TreesConfig:
    """Per-channel gradient-boosted regression trees (scikit-learn's
    ``HistGradientBoostingRegressor``): at most ``max_iter`` trees of ``max_leaf_nodes`` leaves
    (≥ ``min_samples_leaf`` pixels each), learning rate ``lr``, L2 ``l2`` on the leaf values, on
    ``pixels`` random training pixels; ``inner``: the number of trees chosen on training lights
    held out of the fold's fit (as the MLP's training length)."""

    max_iter: int = 300
    lr: float = 0.1
    max_leaf_nodes: int = 31
    min_samples_leaf: int = 40
    l2: float = 0.0
    pixels: int = 60000
    seed: int = 0
    inner: bool = True


#: the trees' target is log(TREES_EPS + π·L_c / E_c): the radiance relative to the light's
#: unshadowed irradiance (scale-free, so a tree generalises across light intensities), in log
#: so dark pixels count as the perceptual score counts them
TREES_EPS = 1e-3


def _tree_rows(feats: Features, inputs, idx, weight, targets=None):
    """(x [N, F], E [N, 3], y [N, 3] or None, pixel index): the weighted pixels of lights ``idx``
    (``inputs``: ``feats.inputs()``, computed once by the caller)."""
    x = inputs[list(idx)]
    e = np.maximum(feats.bases[list(idx)][..., 0, :], 1e-12)
    w = np.broadcast_to(np.asarray(weight, np.float32), x.shape[:3])
    sel = np.flatnonzero(w.reshape(-1) > 0)
    y = None
    if targets is not None:
        ratio = np.pi * np.maximum(np.asarray(targets, np.float64), 0.0) / e
        y = np.log(TREES_EPS + ratio).reshape(-1, 3)[sel]
    return x.reshape(-1, x.shape[-1])[sel], e.reshape(-1, 3)[sel], y, sel


def _fit_trees(x, y, cfg: TreesConfig, n_iter: int | None = None) -> list:
    from sklearn.ensemble import HistGradientBoostingRegressor

    rng = np.random.default_rng(cfg.seed)
    sel = np.arange(x.shape[0])
    if sel.size > cfg.pixels:
        sel = np.sort(rng.choice(sel, cfg.pixels, replace=False))
    return [HistGradientBoostingRegressor(
        max_iter=int(n_iter or cfg.max_iter), learning_rate=cfg.lr, max_leaf_nodes=cfg.max_leaf_nodes,
        min_samples_leaf=cfg.min_samples_leaf, l2_regularization=cfg.l2, early_stopping=False,
        random_state=cfg.seed).fit(x[sel], y[sel, c]) for c in range(3)]


def _tree_images(models, feats: Features, inputs, idx, weight, every: int | None = None):
    """[len(idx), H, W, 3] the trees' images; with ``every``: [S, len(idx), H, W, 3] after every
    ``every``-th tree (one staged pass per channel)."""
    x, e, _, sel = _tree_rows(feats, inputs, idx, weight)
    shape = (len(idx),) + feats.bases.shape[1:3] + (3,)
    if every is None:
        g = np.stack([m.predict(x) for m in models], -1)[None] if sel.size else np.zeros((1, 0, 3))
    else:
        g = np.stack([np.stack([p for i, p in enumerate(m.staged_predict(x), start=1) if i % every == 0])
                      for m in models], -1) if sel.size else np.zeros((models[0].n_iter_ // every, 0, 3))
    out = np.zeros((g.shape[0], int(np.prod(shape[:3])), 3), np.float32)
    out[:, sel] = np.maximum(np.exp(g) - TREES_EPS, 0.0) * e[None] / np.pi
    out = out.reshape((g.shape[0],) + shape) * feats.mask[None, None, ..., None]
    return out[0] if every is None else out


def trees_cross_validated_images(train_feats: Features, train_names, targets: np.ndarray, weight,
                                 exposure: float, folds, score_feats: Features, score_names,
                                 cfg: TreesConfig = TreesConfig(),
                                 chosen: list | None = None) -> tuple[np.ndarray, float]:
    """Every scored light predicted by gradient-boosted trees trained on its fold's training
    lights (arguments as :func:`cross_validated_images`, without stacking).

    Per pixel and channel the trees predict log(ε + π·L_c/E_c) from the MLP's inputs
    (:meth:`Features.inputs`); the image is (exp(g) − ε)·E/π, so it scales with the light. With
    ``cfg.inner`` (and ≥ 3 training lights) the number of trees is chosen by the fit's ``log``
    loss on a third of the training lights held out of a first fit (every 10th tree count), then
    the trees are refitted on all of them with that count. ``chosen`` collects the counts.

    Returns:
        ([len(score_names), H, W, 3] images, training seconds).
    """
    import time

    from ..fit.losses import encode

    out = np.zeros(score_feats.bases.shape[:3] + (3,), np.float32)
    t0 = time.perf_counter()
    targets = np.asarray(targets, np.float32)
    x_train = train_feats.inputs()
    x_score = x_train if score_feats is train_feats else score_feats.inputs()
    for train, held in folds:
        idx = [train_names.index(n) for n in train]
        n_iter = cfg.max_iter
        if cfg.inner and len(idx) >= 3:
            val = idx[1::3]
            fit_idx = [i for i in idx if i not in val]
            x, _, y, _ = _tree_rows(train_feats, x_train, fit_idx, weight, targets[fit_idx])
            models = _fit_trees(x, y, cfg)
            w = np.broadcast_to(np.asarray(weight, np.float32), (len(val),) + targets.shape[1:3])[..., None]
            want = np.asarray(encode(targets[val], "log", exposure))
            every = min(10, cfg.max_iter)
            staged = _tree_images(models, train_feats, x_train, val, weight, every)  # [S, V, H, W, 3]
            errs = [float(np.sum(w * (np.asarray(encode(img, "log", exposure)) - want) ** 2))
                    for img in staged]
            n_iter = every * (int(np.argmin(errs)) + 1)
        x, _, y, _ = _tree_rows(train_feats, x_train, idx, weight, targets[idx])
        models = _fit_trees(x, y, cfg, n_iter)
        if chosen is not None:
            chosen.append(n_iter)
        sidx = [score_names.index(n) for n in held]
        out[sidx] = _tree_images(models, score_feats, x_score, sidx, weight if score_feats is train_feats
                                 else np.ones(score_feats.mask.shape, np.float32))
    return out, time.perf_counter() - t0
