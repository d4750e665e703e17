"""Fitting a model that is linear in its coordinates: the image is A·z + b exactly, so the fit
needs one image Jacobian and no render after it.

A model whose every term is :attr:`~difftrans.render.term.Term.linear` (the view-dependent table,
a baked ramp, a fitted pre-integrated grid, Lambert's albedo) renders ``m(z) = A z + b`` in its
box coordinates ``z`` (:mod:`difftrans.render.constraints`): A = ∂m/∂z, one forward-mode
column per coordinate (:func:`image_jacobian`), is computed once for the fit's data and shared by
every fold, start and inner fit (the lights a fold trains on only change the weights). A is
sparse — a table texel reaches only the pixels whose (n·l, v·l) fall next to it — and is kept
as a SciPy CSR matrix.

The loss stays nonlinear (the encoding f of :mod:`difftrans.fit.losses`, e.g. CIELAB after the
exposure and the smooth clip), so the fit is Gauss–Newton on r(z) = (f(A z + b) − t)·√w in the
same projected Levenberg–Marquardt loop as every ``lm`` fit (:func:`~difftrans.fit.optimize.
lm_loop`): per iteration the per-pixel 3 × 3 Jacobians F of f (JAX), J = blockdiag(F)·A and
JᵀJ (sparse products), plus the terms' regulariser residuals and their Jacobian (small: one
column per coordinate of a function of the parameters alone). With ``A`` fixed, an iteration costs
a few milliseconds where a dense one re-renders n forward-mode columns; this is variable
projection's degenerate case, with no nonlinear parameter left outside the solve.

Residuals, normaliser and offset are those of :func:`difftrans.fit.fitting.objectives`, so a
loss value here is the same number any other optimiser reports for the same parameters. Losses
that compare neighbouring pixels (``flip``) are not per pixel and are not fitted here.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from ..errors import FieldError
from ..render.constraints import from_box, to_box
from ..render.model import Model
from .losses import encode, loss_norm, ramp_residuals

__all__ = ["LinearImage", "image_jacobian", "linear_problem", "PER_PIXEL_LOSSES", "CHUNK_ENTRIES"]

#: losses whose residuals are a function of one pixel at a time (``flip`` adds pixel differences)
PER_PIXEL_LOSSES = ("lab", "log", "srgb", "l2")
#: losses that encode each channel alone (their per-pixel Jacobian F is diagonal)
ELEMENTWISE_LOSSES = ("log", "srgb", "l2")
#: the dense Jacobian block computed at once has at most this many entries (128 MiB of float32)
CHUNK_ENTRIES = 32 * 2**20
#: the listed pairs of :func:`_weighted_gram` at most (≈ 80 MiB); above, the sparse product
GRAM_PAIRS = 4 * 2**20


@dataclass(frozen=True)
class LinearImage:
    """``m(z) = A z + b``: the film-aligned images of every fit light, flattened [L·H·W·3].

    Attributes:
        A: [M, n] SciPy CSR, ∂m/∂z (float64).
        b: [M] the image at z = 0 (float64).
        shape: (L, H, W, 3).
        unravel: flat coordinates -> the box-coordinate pytree.
    """

    A: sp.csr_matrix
    b: np.ndarray
    shape: tuple
    unravel: object

    def image(self, z: np.ndarray) -> np.ndarray:
        return self.A @ z + self.b

    @cached_property
    def gram(self):
        """w [M] -> Aᵀ diag(w) A [n, n] (:func:`_weighted_gram`; built once, shared by folds)."""
        return _weighted_gram(self.A)


@lru_cache(maxsize=32)
def _jvp_block(model: Model, unravel):
    """jit((z, basis [c, n], buffers, lights, film) -> [c, M]): c forward-mode columns of the
    film-aligned images (one compile per model and block shape)."""
    cons = model.constraints

    def images(zf, buffers, lights, film):
        p = from_box(cons, unravel(zf))
        return (model.render_lights(p, buffers, lights) * film[None, :, :, None]).reshape(-1)

    def block(zf, basis, buffers, lights, film):
        fn = lambda v: jax.jvp(lambda x: images(x, buffers, lights, film), (zf,), (v,))[1]  # noqa: E731
        return images(zf, buffers, lights, film), jax.vmap(fn)(basis)

    return jax.jit(block)


def image_jacobian(model: Model, data) -> LinearImage:
    """A and b of a :attr:`~difftrans.render.model.Model.linear` model over ``data``'s fit lights
    (a :class:`~difftrans.fit.fitting.FitData`), by forward mode in blocks of at most
    :data:`CHUNK_ENTRIES` entries.

    Raises:
        ValueError: the model is not linear.
    """
    if not model.linear:
        raise ValueError(f"model {model.name}: not every term is linear in its coordinates.")
    p0 = model.init(data.prior)
    flat, unravel = jax.flatten_util.ravel_pytree(to_box(model.constraints, p0))
    n = int(flat.size)
    lights = data.inputs.subset(data.fit_lights)
    film = jnp.asarray(data.film)
    shape = tuple(np.asarray(data.targets).shape)
    m_size = int(np.prod(shape))
    c = int(max(1, min(n, CHUNK_ENTRIES // max(m_size, 1))))
    fn = _jvp_block(model, unravel)
    cols, y = [], None
    eye = np.eye(n, dtype=np.float32)
    for start in range(0, n, c):
        basis = np.zeros((c, n), np.float32)
        k = min(c, n - start)
        basis[:k] = eye[start:start + k]
        y, block = fn(flat, jnp.asarray(basis), data.inputs.buffers, lights, film)
        blk = np.asarray(block[:k])
        col, row = np.nonzero(blk)  # the sparse entries first: converting the dense block costs more
        cols.append(sp.csr_matrix((blk[col, row].astype(np.float64), (row, col)), shape=(blk.shape[1], k)))
    a = sp.hstack(cols, format="csr")
    a.eliminate_zeros()
    b = np.asarray(y, np.float64) - a @ np.asarray(flat, np.float64)
    return LinearImage(a, b, shape, unravel)


@lru_cache(maxsize=32)
def _pixel_kernels(loss: str):
    """jit((m [P, 3], k [P], t [P, 3], sw [P]) -> (r [P, 3], F [P, 3, 3])) and its value-only
    form: the per-pixel residual (f(m) − t)·sw of the loss and its Jacobian in m."""
    def one(m, k, t, sw):
        return (encode(m, loss, k) - t) * sw

    def both(m, k, t, sw):
        return jax.vmap(one)(m, k, t, sw), jax.vmap(jax.jacfwd(one))(m, k, t, sw)

    return jax.jit(both), jax.jit(jax.vmap(one))


@lru_cache(maxsize=32)
def _penalty_kernels(model: Model, smoothness: float, unravel):
    """jit(z -> (r_p, ∂r_p/∂z)): the regulariser residuals of :func:`~.fitting.objectives` in box
    coordinates and their (dense, small) Jacobian."""
    cons = model.constraints

    def pen(zf):
        p = from_box(cons, unravel(zf))
        parts = [model.penalty_residuals(p)]
        if smoothness > 0:
            parts.append(np.sqrt(smoothness) * ramp_residuals(p, cons))
        return jnp.concatenate(parts)

    return jax.jit(lambda z: (pen(z), jax.jacfwd(pen)(z))), jax.jit(pen)


def _weighted_gram(a: sp.csr_matrix):
    """w -> Aᵀ diag(w) A as a dense [n, n] array, for a sparse A of few entries per row.

    Each row r adds w_r·a_r a_rᵀ, whose entries are the products of the row's own entries, so the
    pairs (i, j, a_ri·a_rj) are listed once and every call is one sparse matrix–vector product
    P w over them (a table texel's row has at most a few entries: P has Σ_r nnz_r² of them, one
    row per distinct (i, j)). The product ``(A.T @ diag(w) @ A).toarray()`` rebuilds the product's
    sparsity on every call: 10× slower for the default table (384 coordinates, 27 648 rows).
    Rows with many entries would make P large: above :data:`GRAM_PAIRS` pairs, the product."""
    n = a.shape[1]
    counts = np.diff(a.indptr)
    if int(np.sum(counts.astype(np.int64) ** 2)) > GRAM_PAIRS:  # dense rows: the plain product
        return lambda w: (a.T @ sp.diags(w) @ a).toarray()
    keys, rows, vals = [], [], []
    most = int(counts.max(initial=0))
    for k in range(most):
        for m in range(most):
            r = np.flatnonzero((counts > k) & (counts > m))
            ik, im = a.indptr[r] + k, a.indptr[r] + m
            keys.append(a.indices[ik].astype(np.int64) * n + a.indices[im])
            rows.append(r)
            vals.append(a.data[ik] * a.data[im])
    if not keys:
        return lambda w: np.zeros((n, n))
    uniq, inv = np.unique(np.concatenate(keys), return_inverse=True)
    pairs = sp.csr_matrix((np.concatenate(vals), (inv, np.concatenate(rows))),
                          shape=(uniq.size, a.shape[0]))

    def gram(w):
        h = np.zeros(n * n)
        h[uniq] = pairs @ w
        return h.reshape(n, n)

    return gram


def linear_problem(model: Model, image: LinearImage, batch: tuple, loss: str, smoothness: float = 0.0):
    """(linearise(z) -> (H, g, S), value(z) -> S) of the fit's residuals (see the module) for
    :func:`~difftrans.fit.optimize.lm_loop`, over ``batch`` (a :class:`~.solve.FitBatch`: the
    encoded targets, weights [L, H, W], exposure).

    Raises:
        ValueError: a loss that is not per pixel.
    """
    if loss not in PER_PIXEL_LOSSES:
        raise FieldError("loss", f"the linear fit needs a per-pixel loss ({', '.join(PER_PIXEL_LOSSES)}), "
                         f"got {loss!r}.")
    target, weight, exposure = batch.target, batch.weight, batch.exposure
    shape = image.shape
    n_lights = shape[0]
    w = np.asarray(weight, np.float64)
    norm = float(loss_norm(jnp.asarray(w), shape, loss))
    sw = np.sqrt(np.maximum(w, 0.0) / norm).reshape(-1).astype(np.float32)
    k = np.broadcast_to(np.asarray(exposure, np.float32).reshape((-1,) + (1,) * 2)
                        if np.ndim(exposure) else np.float32(exposure), shape[:3]).reshape(-1)
    k = jnp.asarray(np.ascontiguousarray(k))
    t = jnp.asarray(target).reshape(-1, 3)
    live = np.flatnonzero(sw > 0)
    rows = (3 * live[:, None] + np.arange(3)[None]).reshape(-1)
    a_live = image.A[rows]
    b_live = image.b[rows]
    both, value_only = _pixel_kernels(loss)
    pen, pen_value = _penalty_kernels(model, float(smoothness), image.unravel)
    jsw = jnp.asarray(sw)
    if n_lights * shape[1] * shape[2] != sw.size:
        raise FieldError("batch", "the weights do not match the images.")

    def pixels(z):
        m = np.zeros(sw.size * 3, np.float32)
        m[rows] = a_live @ z + b_live
        return jnp.asarray(m.reshape(-1, 3))

    elementwise = loss in ELEMENTWISE_LOSSES
    a_live_t = a_live.T.tocsr() if elementwise else None

    def linearise(z):
        r, f = both(pixels(z), k, t, jsw)
        r = np.asarray(r, np.float64).reshape(-1)[rows]
        f = np.asarray(f, np.float64)[live]
        rp, jp = (np.asarray(x, np.float64) for x in pen(jnp.asarray(z, jnp.float32)))
        if elementwise:  # F is diagonal: J = diag(F) A, JᵀJ = Aᵀ diag(F²) A
            fd = np.diagonal(f, axis1=1, axis2=2).reshape(-1)
            w_all = np.zeros(image.A.shape[0])
            w_all[rows] = fd * fd
            h = image.gram(w_all)
            g = a_live_t @ (fd * r)
        else:
            fb = sp.bsr_matrix((f, np.arange(live.size), np.arange(live.size + 1)),
                               shape=(3 * live.size, 3 * live.size))
            jac = (fb @ a_live).tocsr()
            h = (jac.T @ jac).toarray()
            g = jac.T @ r
        h = h + jp.T @ jp
        g = np.asarray(g).reshape(-1) + jp.T @ rp
        return h, g, float(r @ r + rp @ rp)

    def value(z):
        r = np.asarray(value_only(pixels(z), k, t, jsw), np.float64).reshape(-1)[rows]
        rp = np.asarray(pen_value(jnp.asarray(z, jnp.float32)), np.float64)
        return float(r @ r + rp @ rp)

    return linearise, value
