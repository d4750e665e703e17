"""A fitted view-dependent lookup table (kind ``vlut``, model ``lut``): the whole lighting function
of a translucent object as a small per-channel table over N·L and V·L (optionally × thickness).

Penner & Borshukov (GPU Pro 2, 2011) bake the diffusion of skin into a 2D texture over (n·l,
curvature); the depth-map trick (Green, GPU Gems ch. 16) reads light through the object from the
light's depth map; the forward-scattering lobes games add for back-lit thin parts (Barré-Brisebois
& Bouchard, GDC 2011: pow(saturate(V·−L), p); Filament's subsurface model: exp2(saturate(V·−L)·p
− p)) are functions of V·L. This kind fits the table those tricks would bake, directly:

    L = (1/π) · E · T_c(n·l, v·l[, t]) · V_front

per RGB channel c, with T a K_nl × K_vl table over n·l ∈ [−1, 1] and v·l ∈ [−1, 1] (v towards
the camera, l towards the light: v·l = −1 is a light straight behind the object, the forward
lobe), sampled **bilinearly** like a texture (:func:`~difftrans.render.ramps.lut2d_lookup`:
texel k at lo + k·(hi − lo)/(K − 1), clamped beyond). With ``slices`` ≥ 2 a third axis indexes
the light's depth-map thickness t ∈ [0, t_max] mm (t as :mod:`~difftrans.render.depthmap` reads
it: distance − depth − bias), sampled **trilinearly** (:func:`lut3d_lookup`). The table folds
the albedo in, as the baked wrap ramp and the pre-integrated table do (T = albedo · wrap(n·l)
is wrap lighting, so "radiance = T/π · E"). ``shadows``: the shadow map attenuates only the side
facing the light (n·l > 0), as for wrap (:func:`~difftrans.render.model.front_visibility`).

Parametrisations (``vl_form``):

* ``grid``: the table itself, ``table`` [K_nl, K_vl(, K_t), 3] ≥ 0 (``monotone``: non-decreasing
  along n·l, :class:`~difftrans.render.constraints.MonotoneIncreasing`, the physics of a lit side).
* ``poly``: a low-order polynomial in v·l per n·l texel (and thickness slice), stored as
  **Bernstein coefficients** ``coef`` [K_nl, n + 1(, K_t), 3] ≥ 0 of degree n = ``vl_degree`` in
  x = (v·l + 1)/2:  T(n·l_i, v·l) = Σ_k coef_ik · C(n, k) xᵏ (1 − x)ⁿ⁻ᵏ. For n = 2 this is exactly
  A(n·l) + B(n·l)·v·l + C(n·l)·(v·l)² (a change of basis), and non-negative coefficients make the
  table non-negative for every v·l (and monotone coefficients make it monotone in n·l). ``prepare``
  expands it to the K_nl × K_vl(× K_t) table the shader samples (exported as that texture).

Regularisation (the term's ``penalty``, added to the loss by the fitter): the roughness of the
expanded table along each axis a,

    P = Σ_a w_a · mean((Δ²_a T)²),   Δ²_a = second difference along axis a,

in the table's own unit (T is a unitless reflectance, so P is in the loss's units per unit of
squared reflectance curvature). It is not divided by the table's own scale: a normaliser that
depends on T rewards inflating the texels no light constrains (a converged least-squares fit
found that: mean(T²) grew and the "smooth" table generalised worse than a free one).

with w_a = ``smooth_nl``, ``smooth_vl``, ``smooth_t`` (defaults 0.3, 3, 0.3: ``smooth_nl`` and
``smooth_vl`` are the weights nested cross-validation chose in every outer fold on the skin
sphere ring, 32² fit view, 6–7 training lights per fold, log loss, converged fits —
``benchmarks/lut_weights.py --loss log``; ``smooth_t`` is scaled like ``smooth_nl``, not measured;
under the ``lab`` loss, whose values are about 10⁴ times larger, the same measurement chose
10⁴–10⁶, see BENCHMARKS.md). It is exactly zero for a table linear
along each axis and positive otherwise, so between (and beyond) the few v·l values the training
lights reach, the table is carried linearly instead of staying wherever it started.
:func:`difftrans.fit.regularisation.choose_weights` picks the weights by cross-validation over
the training lights.

Prior: the default ``init`` is wrap lighting from the material (T = albedo · max((n·l + w)/(1 +
w), 0), the same in every v·l column and thickness slice, floored at 5 % of its maximum so
every texel can move: :func:`_valid`); :func:`lut_from_model` initialises the
table from any fitted single-point model (wrap, depth-map transmission, pre-integrated) by
evaluating its lighting function on the table's grid.

Export (``tables``): the table as a K_nl × K_vl texture (columns n·l, rows v·l); with thickness,
one atlas of the K_t slices stacked along v (rows s·K_vl … s·K_vl + K_vl − 1 hold slice s; see
:mod:`difftrans.render.tables`), sampled with two bilinear taps and a lerp between slices.

Names: the kind is ``vlut`` ("view-dependent LUT": its params key, texture ``vlut_table`` and
shader constants ``DT_VLUT_*``; distinct from the pre-integrated kind's ``lut`` option) and the
model ``lut`` (``--model lut``), the trick a game ships: one lookup texture.

Conventions: t and t_max in mm, E in W/mm², output [Hk, Wk, 3] radiance, tables [K_nl, K_vl(,
K_t), 3] with n·l on axis 0.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import FieldError, InputError
from . import shadowmap
from .buffers import Buffers, LightInput, LightMap, Screen
from .constraints import MonotoneIncreasing, Positive
from .depthmap import T_MAX_DEFAULT, t_max_prior
from .diffuse import BIAS_OPTION, shadows_option, wrap_function, wrap_term
from .lights import DIRECTIONAL, LightArrays
from .model import SHADOW_BIAS, Prior, front_visibility
from .numerics import dot
from .ramps import lut2d_lookup, ramp_lookup
from .tables import table_of
from .term import Axis, GLNeeds, Nesting, Option, Param, Term, TermKind

__all__ = ["VLutTable", "VLutPoly", "VL_FORMS", "vlut_term", "lut3d_lookup", "bernstein_basis",
           "smoothness_penalty", "smoothness_residuals", "table_axes", "lut_from_model", "VLUT"]

VL_FORMS = ("grid", "poly")
#: the passes a model may read for :func:`lut_from_model` (single surface points, one light)
POINT_PASSES = frozenset({"screen", "shadow_map", "depth_map", "curvature"})

#: the smallest start value of a texel, relative to its channel's maximum (see :func:`_valid`)
FLOOR = 0.05

_VALUE = "view-dependent lighting T(n.l, v.l[, t]), albedo folded in (radiance = T/pi * E)"


class VLutTable(NamedTuple):
    table: jax.Array  # [K_nl, K_vl(, K_t), 3] T values, ≥ 0


class VLutPoly(NamedTuple):
    coef: jax.Array  # [K_nl, n + 1(, K_t), 3] Bernstein coefficients in v·l, ≥ 0


def lut3d_lookup(table, x, y, z, x_range=(0.0, 1.0), y_range=(0.0, 1.0), z_range=(0.0, 1.0)):
    """Trilinear lookup in a [Kx, Ky, Kz, C] table spanning x_range × y_range × z_range
    (clamped; texel k at lo + k·(hi − lo)/(K − 1), as :func:`~.ramps.lut2d_lookup`) -> [..., C]."""

    def axis(v, rng, k):
        s = jnp.clip((v - rng[0]) / (rng[1] - rng[0]), 0.0, 1.0) * (k - 1)
        i0 = jnp.clip(jnp.floor(s).astype(jnp.int32), 0, max(k - 2, 0))
        return i0, jnp.minimum(i0 + 1, k - 1), (s - i0)[..., None]

    i0, i1, fx = axis(x, x_range, table.shape[0])
    j0, j1, fy = axis(y, y_range, table.shape[1])
    k0, k1, fz = axis(z, z_range, table.shape[2])
    out = 0.0
    for i, wx in ((i0, 1 - fx), (i1, fx)):
        for j, wy in ((j0, 1 - fy), (j1, fy)):
            out = out + table[i, j, k0] * (wx * wy * (1 - fz)) + table[i, j, k1] * (wx * wy * fz)
    return out


def bernstein_basis(k_vl: int, degree: int) -> jnp.ndarray:
    """[K_vl, degree + 1] Bernstein polynomials of x = (v·l + 1)/2 at the table's v·l texels."""
    x = np.linspace(0.0, 1.0, k_vl)[:, None]
    k = np.arange(degree + 1)[None, :]
    binom = np.array([math.comb(degree, i) for i in range(degree + 1)], float)[None, :]
    return jnp.asarray(binom * x**k * (1.0 - x) ** (degree - k), jnp.float32)


def _second_difference_ms(x, axis: int):
    n = x.shape[axis]
    if n < 3:
        return 0.0
    a = jax.lax.slice_in_dim(x, 2, n, axis=axis)
    b = jax.lax.slice_in_dim(x, 1, n - 1, axis=axis)
    c = jax.lax.slice_in_dim(x, 0, n - 2, axis=axis)
    d2 = a - 2.0 * b + c
    return jnp.mean(d2 * d2)


def smoothness_penalty(table, weights):
    """Σ_a w_a · mean((Δ²_a T)²) over the table's lookup axes (n·l, v·l[, t]).

    Args:
        table: [K_nl, K_vl(, K_t), C].
        weights: one weight per lookup axis (numbers or a traced [n_axes] array); an axis of
            fewer than 3 texels has no second difference and adds 0.

    Returns:
        a scalar ≥ 0, quadratic in the table (scaling T by c scales it by c²).
    """
    n_axes = table.ndim - 1
    if len(weights) != n_axes:
        raise FieldError("weights", f"need one weight per table axis ({n_axes}), got {len(weights)}.")
    total = 0.0
    for a in range(n_axes):
        total = total + weights[a] * _second_difference_ms(table, a)
    return total


def smoothness_residuals(table, weights):
    """The residual vector whose sum of squares is :func:`smoothness_penalty` (the term's
    ``penalty``, so that least-squares optimisers see the regulariser): per axis a the second
    differences × √(w_a / count_a): linear in the table, so a least-squares fit of a linear
    model stays linear."""
    n_axes = table.ndim - 1
    if len(weights) != n_axes:
        raise FieldError("weights", f"need one weight per table axis ({n_axes}), got {len(weights)}.")
    out = [jnp.zeros((0,), table.dtype)]
    for a in range(n_axes):
        n = table.shape[a]
        if n < 3:
            continue
        d2 = (jax.lax.slice_in_dim(table, 2, n, axis=a) - 2.0 * jax.lax.slice_in_dim(table, 1, n - 1, axis=a)
              + jax.lax.slice_in_dim(table, 0, n - 2, axis=a))
        # √w with w ≥ 0 (a weight of 0 gives zero residuals); the weights are never differentiated
        out.append((d2 * jnp.sqrt(jnp.maximum(weights[a], 0.0) / d2.size)).reshape(-1))
    return jnp.concatenate(out)


def table_axes(options: dict) -> tuple[Axis, ...]:
    """The lookup axes of a ``vlut`` term's table (n·l, v·l[, thickness])."""
    axes = (Axis("n_dot_l", "cosine", -1.0, 1.0), Axis("v_dot_l", "cosine", -1.0, 1.0))
    if options["slices"]:
        axes += (Axis("thickness", "mm", 0.0, float(options["t_max"])),)
    return axes


def _wrap_prior(prior: Prior, k_nl: int) -> np.ndarray:
    """[K_nl, 3] wrap lighting albedo · max((n·l + w)/(1 + w), 0) with the material's guesses."""
    wp = wrap_term().init(prior)
    nl = jnp.linspace(-1.0, 1.0, k_nl)[:, None]
    return np.asarray(wrap_function(nl, wp.wrap) * wp.albedo, np.float32)


def _valid(table: np.ndarray, monotone: bool, floor: float = FLOOR) -> np.ndarray:
    """Values a table's constraint produces, as a start for the optimiser: ≥ ``floor`` × the
    channel's maximum (and ≥ 1e-4), non-decreasing along n·l when ``monotone``.

    The floor keeps every texel out of the flat tail of the softplus: a texel at 1e-3 sits at
    u ≈ −7, and Adam moves u by about its learning rate per step, so a back-lit texel the data
    wants at 0.5 would take ~140 steps to start contributing (measured: a plateau of the loss)."""
    t = np.asarray(table, np.float64)
    peak = t.reshape(-1, t.shape[-1]).max(axis=0)
    t = np.maximum(t, np.maximum(floor * peak, 1e-4))
    if monotone:
        t = np.maximum.accumulate(t, axis=0)
    return t.astype(np.float32)


def vlut_term(table_size: tuple[int, int] = (16, 8), slices: int = 0,
              t_max: float | None = None, vl_form: str = "grid", vl_degree: int = 2,
              monotone: bool = False, smooth_nl: float = 0.3, smooth_vl: float = 3.0,
              smooth_t: float = 0.3, shadows: bool = True, bias: float = SHADOW_BIAS,
              name: str = "vlut") -> Term:
    """The view-dependent lookup-table term (see the module docstring).

    Args:
        table_size: (K_nl, K_vl) texels of the sampled table.
        slices: K_t thickness slices over [0, t_max] (0: no thickness axis; else ≥ 2).
        t_max: thickness the slices span, mm (None: :data:`~.depthmap.T_MAX_DEFAULT`; the model
            factory sets the scene's scale).
        vl_form: ``grid`` (free table) or ``poly`` (Bernstein polynomial in v·l of ``vl_degree``).
        monotone: non-decreasing along n·l.
        smooth_nl, smooth_vl, smooth_t: smoothness penalty weights (0: off).
        shadows: front-side shadow-map visibility; bias: shadow- and depth-map bias, mm.
    """
    if vl_form not in VL_FORMS:
        raise FieldError("vl_form", f"use one of {VL_FORMS}, got {vl_form!r}.")
    k_nl, k_vl = (int(k) for k in table_size)
    if k_nl < 2 or k_vl < 2:
        raise FieldError("table_size", f"the table needs >= 2 texels per axis, got {list(table_size)}.")
    if slices == 1:
        raise FieldError("slices", "a thickness axis needs >= 2 slices (0 switches it off), got 1.")
    t_max = float(t_max if t_max is not None else T_MAX_DEFAULT) if slices else 0.0
    poly = vl_form == "poly"
    degree = int(vl_degree) if poly else 0
    weights = (float(smooth_nl), float(smooth_vl)) + ((float(smooth_t),) if slices else ())
    options = {"table_size": [k_nl, k_vl], "slices": int(slices), "t_max": t_max,
               "vl_form": vl_form, "vl_degree": degree, "monotone": bool(monotone),
               "smooth_nl": weights[0], "smooth_vl": weights[1],
               "smooth_t": weights[2] if slices else 0.0, "shadows": bool(shadows),
               "bias": float(bias)}
    axes = table_axes(options)
    tail = (slices,) if slices else ()
    cons = MonotoneIncreasing() if monotone else Positive()
    if poly:
        basis = bernstein_basis(k_vl, degree)
        params = VLutPoly(Param((k_nl, degree + 1) + tail + (3,), cons, "unitless",
                                f"Bernstein coefficients (degree {degree} in x = (v.l + 1)/2) of "
                                "T per n.l texel" + (" and thickness slice" if slices else "")
                                + "; T = sum_k coef_k C(n,k) x^k (1-x)^(n-k), albedo folded in"))
    else:
        basis = None
        params = VLutTable(Param((k_nl, k_vl) + tail + (3,), cons, "unitless", _VALUE, axes))

    def table_of_params(p):
        return _expand(p.coef, basis) if poly else p.table

    def init(prior: Prior):
        f = _wrap_prior(prior, k_nl)  # [K_nl, 3], the same in every v·l column and slice
        k2 = degree + 1 if poly else k_vl
        shape = (k_nl, k2) + tail + (3,)
        return type(params)(jnp.asarray(_valid(np.broadcast_to(
            f.reshape((k_nl, 1) + (1,) * len(tail) + (3,)), shape), monotone)))

    def render(p, buffers: Buffers, light: LightInput, sh, aux=None):
        tab = table_of_params(p) if aux is None else aux
        s = buffers.screen
        nl = sh.n_dot_l[..., 0]
        vl = dot(s.view, sh.wi)[..., 0]
        if slices:
            t = shadowmap.depth_thickness(light.depth_map, s.position, bias)
            f = lut3d_lookup(tab, nl, vl, t, (-1.0, 1.0), (-1.0, 1.0), (0.0, t_max))
        else:
            f = lut2d_lookup(tab, nl, vl, (-1.0, 1.0), (-1.0, 1.0))
        vis = front_visibility(buffers, light, bias, sh.n_dot_l) if shadows else 1.0
        return sh.mask * f / jnp.pi * sh.irradiance * vis

    penalty = None
    if any(w > 0 for w in weights):
        def penalty(p):
            return smoothness_residuals(table_of_params(p), weights)

    passes = ({"shadow_map"} if shadows else set()) | ({"depth_map"} if slices else set())
    return Term(spec=VLUT, name=name, params=params, init=init, render=render,
                prepare=lambda p, buffers: table_of_params(p), penalty=penalty,
                passes=frozenset(passes), options=options, linear=True,
                shadow_bias=bias if shadows else None)


def _expand(coef, basis):
    """The table [K_nl, K_vl(, K_t), 3] of Bernstein coefficients [K_nl, n + 1(, K_t), 3]."""
    return jnp.einsum("ik...,jk->ij...", coef, basis)


# ---------------------------------------------------------------------------------------------
# the prior from a poorer model
# ---------------------------------------------------------------------------------------------


def _grid_inputs(nl, vl, t, curvature: float, eta: float, bias: float):
    """Buffers and one directional light that put sample i at (n·l_i, v·l_i) with depth-map
    thickness t_i + ``bias`` (so a term with that bias reads t_i) and no shadowing."""
    n = nl.size
    sn, sv = np.sqrt(np.clip(1.0 - nl**2, 0.0, 1.0)), np.sqrt(np.clip(1.0 - vl**2, 0.0, 1.0))
    # the light travels along −z (l = +z); n and v in the x–z plane on the same side, so n·v is
    # as large as the two angles allow (the most frontal view of that (n·l, v·l) pair)
    normal = np.stack([sn, np.zeros(n), nl], -1)
    view = np.stack([sv, np.zeros(n), vl], -1)
    # an orthographic map of constant depth D0 from the plane z = Z0: a point at height z is
    # Z0 − z from the light, so z = Z0 − D0 − (t + bias) gives depth-map thickness t + bias
    z0, d0, half, far = 1000.0, 500.0, 10.0, 1e7
    pos = np.stack([np.zeros(n), np.zeros(n), z0 - d0 - (t + bias)], -1)
    f = lambda a: jnp.asarray(np.asarray(a, np.float32)[None])  # noqa: E731  [1, N, ...]
    ones = np.ones(n)
    screen = Screen(mask=f(ones), position=f(pos), normal=f(normal), geo_normal=f(normal),
                    uv=f(np.zeros((n, 2))), view=f(view), distance=f(ones),
                    curvature=f(np.full(n, curvature)), supersample=1)
    vp = np.diag([1.0 / half, 1.0 / half, 0.0, 1.0]).astype(np.float32)

    def lmap(depth):
        return LightMap(depth=jnp.full((2, 2), depth, jnp.float32),
                        normal=jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], jnp.float32), (2, 2, 3)),
                        view_proj=jnp.asarray(vp), origin=jnp.asarray([0.0, 0.0, z0], jnp.float32),
                        axis=jnp.asarray([0.0, 0.0, -1.0], jnp.float32),
                        ortho=jnp.asarray(1.0, jnp.float32), far=jnp.asarray(far, jnp.float32))

    light = LightArrays(kind=jnp.asarray(DIRECTIONAL, jnp.int32), position=jnp.zeros(3, jnp.float32),
                        direction=jnp.asarray([0.0, 0.0, -1.0], jnp.float32),
                        intensity=jnp.ones(3, jnp.float32), cutoff=jnp.asarray(1.0, jnp.float32),
                        beam=jnp.asarray(0.5, jnp.float32))
    return (Buffers(screen=screen, eta=eta),
            LightInput(light=light, depth_map=lmap(d0), shadow_map=lmap(far)))


def lut_from_model(model, params: dict, term: Term | None = None, *, radius: float = 10.0,
                   curvature: float | None = None, eta: float = 1.3, floor: float = FLOOR):
    """The ``vlut`` parameters that reproduce a (poorer) model's lighting function: the prior a
    table starts from when it generalises a fitted wrap, depth-map or pre-integrated model.

    The model is evaluated at one surface point per table texel, lit by a directional light of
    unit irradiance (so T = π · radiance): n·l and v·l at the texel's values and, with thickness
    slices, depth-map thickness at the slice's t. Without slices the thickness is that of a
    sphere of ``radius`` (the chord 2·r·max(−n·l, 0) mm, what a depth map measures there).
    ``poly`` tables get the least-squares Bernstein coefficients over the v·l texels (exact
    for a model that does not depend on v·l, as these do not). Values are made a valid start
    for the constraint (≥ ``floor`` × the channel's maximum; running maximum along n·l when
    ``monotone``).

    Args:
        model: a :class:`~difftrans.render.model.Model` reading single surface points only (its
            passes within screen, shadow_map, depth_map, curvature).
        params: its parameters.
        term: the ``vlut`` term to initialise (default: the kind's defaults).
        radius: the sphere whose thickness stands in without slices, mm.
        curvature: the mean curvature pre-integrated terms see, 1/mm (default 1/radius).
        eta: the boundary's index (Fresnel-using terms).
        floor: the smallest texel value relative to its channel's maximum (0: the model's
            values as they are, ≥ 1e-4).

    Raises:
        ValueError: a model that reads whole-surface passes (texture space, fog), or ``term``
            not a vlut term.
    """
    term = term if term is not None else VLUT.make()
    if term.kind != "vlut":
        raise FieldError("term", f"lut_from_model fills a vlut term, got a {term.kind!r} term.")
    extra = model.passes - POINT_PASSES
    if extra or model.over_backdrop:
        raise InputError(f"model {model.name}: lut_from_model evaluates a lighting function at single "
                         f"surface points; passes {sorted(extra) or ['backdrop']} need a whole "
                         "surface or volume (use a wrap, depthmap or preintegrated model).")
    o = term.options
    k_nl, k_vl = o["table_size"]
    k_t = o["slices"]
    nl = np.linspace(-1.0, 1.0, k_nl)
    vl = np.linspace(-1.0, 1.0, k_vl)
    if k_t:
        ts = np.linspace(0.0, o["t_max"], k_t)
        g_nl, g_vl, g_t = np.meshgrid(nl, vl, ts, indexing="ij")
    else:
        g_nl, g_vl = np.meshgrid(nl, vl, indexing="ij")
        g_t = 2.0 * radius * np.maximum(-g_nl, 0.0)
    shape = g_nl.shape
    buffers, light = _grid_inputs(g_nl.ravel(), g_vl.ravel(), g_t.ravel(),
                                  1.0 / radius if curvature is None else curvature, eta, o["bias"])
    radiance = np.asarray(jax.jit(model.__call__)(params, buffers, light), np.float64)[0]  # [N, 3]
    table = (np.pi * radiance).reshape(shape + (3,))
    if o["vl_form"] == "grid":
        return VLutTable(jnp.asarray(_valid(table, o["monotone"], floor)))
    basis = np.asarray(bernstein_basis(k_vl, o["vl_degree"]), np.float64)
    coef = np.einsum("kj,ij...->ik...", np.linalg.pinv(basis), table)
    return VLutPoly(jnp.asarray(_valid(coef, o["monotone"], floor)))


# ---------------------------------------------------------------------------------------------
# nesting: the table holds wrap lighting
# ---------------------------------------------------------------------------------------------


def _wrap_column(parent: Term, p, k_nl: int):
    """[K_nl, 3] the wrap term's lighting function albedo·f(n·l) (a baked ramp: the ramp
    itself) at the table's n·l texels."""
    nl = jnp.linspace(-1.0, 1.0, k_nl)
    variant = parent.options["variant"]
    if variant == "baked":
        return ramp_lookup(jnp.asarray(p.ramp, jnp.float32), nl, -1.0, 1.0)
    return wrap_function(nl[:, None], jnp.asarray(p.wrap, jnp.float32), variant) * jnp.asarray(
        p.albedo, jnp.float32)


def _from_wrap(term: Term, parent: Term, p) -> VLutTable | VLutPoly:
    """The table of the wrap function, T(n·l_i, v·l, t) = albedo·f(n·l_i) in every v·l column
    and thickness slice (``poly``: every Bernstein coefficient, whose basis sums to 1), with
    wrap's lit-side shadow: wrap lighting wherever f is linear across a texel interval (the
    lookup is bilinear), i.e. everywhere but the interval around the kink at n·l = −w."""
    o = term.options
    k_nl, k_vl = o["table_size"]
    poly = o["vl_form"] == "poly"
    tail = (o["slices"],) if o["slices"] else ()
    f = _wrap_column(parent, p, k_nl).reshape((k_nl, 1) + (1,) * len(tail) + (3,))
    shape = (k_nl, o["vl_degree"] + 1 if poly else k_vl) + tail + (3,)
    return (VLutPoly if poly else VLutTable)(jnp.broadcast_to(f, shape))


# ---------------------------------------------------------------------------------------------
# export hooks
# ---------------------------------------------------------------------------------------------


def _tables(t, p):
    o = t.options
    table = np.asarray(t.prepare(p, None), np.float32)
    layout = ""
    if o["slices"]:
        layout = (f"; a {o['slices']}-slice atlas: rows s*{o['table_size'][1]} .. "
                  f"(s+1)*{o['table_size'][1]}-1 hold thickness slice s (t = s*t_max/(K_t-1))")
    if o["vl_form"] == "grid":
        return [table_of(f"{t.name}_table", f"{t.name}.table", table, table_axes(o),
                         _VALUE + ", unitless", "fitted", "the fitted table" + layout)]
    note = (f"the fitted Bernstein coefficients (degree {o['vl_degree']} in v.l) expanded at the "
            f"{o['table_size'][1]} v.l texels, exactly as the JAX model's prepare" + layout)
    return [table_of(f"{t.name}_table", f"{t.name}.table", table, table_axes(o),
                     _VALUE + ", unitless", "computed", note)]


def _shader(b, t, p):
    o = t.options
    T = t.name
    b.const("float", b.upper(T, "bias"), o["bias"], "shadow-map (and depth-map) bias, mm")
    vis = b.visibility(o["shadows"], b.upper(T, "bias"), front=True)
    if o["vl_form"] == "poly":
        b.notes.append(f"{T}: the table was expanded from a degree-{o['vl_degree']} Bernstein "
                       "polynomial in v.l per n.l texel (coefficients in engine.json)")
    thick, what = "", "T(n.l, v.l)"
    if o["slices"]:
        b.need("depth")
        b.depth_filter = "bilinear"
        K = b.upper(T, "t_max")
        b.const("float", K, o["t_max"], "thickness the slices span (0 .. t_max), mm")
        thick = f"    float t = dt_depth_thickness(s.position, {b.upper(T, 'bias')});\n"
        f = b.lookup3(f"{T}.table", ("nl", "-1.0", "1.0"), ("vl", "-1.0", "1.0"), ("t", "0.0", K),
                      o["slices"])
        what = "T(n.l, v.l, t), t from the light's depth map"
    else:
        f = b.lookup(f"{T}.table", "nl", "-1.0", "1.0", v=("vl", "-1.0", "1.0"))
    b.code.append(b.r("""\
$f3 dt_term_${T}(DtSurface s, DtLight L, DtIncident inc) {
    // view-dependent LUT: ${what} / pi * E * V (shadows on the lit side only)
    float nl = dot(s.normal, inc.wi);
    float vl = dot(s.view, inc.wi);
${thick}    $f3 f = ${f};
    return f / DT_PI * inc.irradiance * $vis;
}
""", T=T, f=f, vis=vis, thick=thick, what=what))


def _rgb(x) -> list:
    return np.round(np.asarray(x, np.float64), 9).tolist()


def _engine(t, p):
    o = t.options
    k_nl, k_vl = o["table_size"]
    tex = f"{t.name}_table"
    lut = {"texture": f"{tex} (textures.json: {tex}.linear16.png / .linear.exr)",
           "engine_native": False,
           "axes": {"u": "n.l in [-1, 1] (unit normal . unit direction to the light)",
                    "v": "v.l in [-1, 1] (unit direction to the camera . unit direction to the light)"},
           "texels": [k_nl, k_vl] + ([o["slices"]] if o["slices"] else []),
           "radiance": "T / pi * light irradiance E, per light (albedo folded into T)",
           "shadows": "shadow-map visibility on the lit side only (n.l > 0)" if o["shadows"] else "none",
           "usage": ("bind it as a 'subsurface LUT' texture, as pre-integrated skin LUTs are bound "
                     "(Penner 2011: there the v axis is curvature; here it is v.l): linear "
                     "filtering, clamp to edge, sample at u = (clamp((n.l+1)/2,0,1)*(K_nl-1)+0.5)/"
                     "K_nl, v likewise for v.l, in the engine's custom lighting / subsurface "
                     "shading-model function; the exported shader does exactly this")}
    if o["slices"]:
        lut["thickness"] = {"t_max_mm": float(o["t_max"]), "slices": o["slices"], "bias_mm": float(o["bias"]),
                            "layout": f"{o['slices']} slices stacked along v (rows s*{k_vl} .. "
                                      f"(s+1)*{k_vl}-1 = slice s at t = s*t_max/(slices-1)); "
                                      "t from the light's depth map as for depth-map translucency; "
                                      "two bilinear taps and a lerp between slices"}
    if o["vl_form"] == "poly":
        lut["bernstein_coefficients"] = {"degree": o["vl_degree"], "values": _rgb(p.coef),
                                         "note": "T(n.l_i, v.l) = sum_k coef[i, k] C(n,k) x^k (1-x)^(n-k), "
                                                 "x = (v.l + 1)/2; the texture holds it expanded"}
    missing = [f"{t.name} (vlut): a fitted lighting table over (n.l, v.l"
               + (", thickness" if o["slices"] else "") + "); no engine-native parameter takes it "
               "(no engine's subsurface profile is a function of v.l): bind the exported texture "
               "with the exported shader, as a custom subsurface LUT"]
    return {"subsurface_lut": lut}, missing


_WEIGHT = {"lo": 0.0, "hi": 1e8}

VLUT = TermKind(
    name="vlut",
    summary="a fitted lookup table T(n·l, v·l[, thickness]) per channel, smoothness-regularised",
    source="Penner & Borshukov, GPU Pro 2 (2011) LUT with a v·l axis (the forward lobe of "
           "Barré-Brisebois & Bouchard, GDC 2011) and depth-map thickness (Green, GPU Gems ch. 16)",
    options=(
        Option("table_size", (16, 8), "int_pair", lo=2, hi=64, help="texels over (n·l, v·l)"),
        Option("slices", 0, "int", lo=0, hi=16,
               help="thickness slices over [0, t_max] from the depth map (0: none; >= 2)"),
        Option("t_max", T_MAX_DEFAULT, "float", lo=1e-3, hi=1e5, prior=t_max_prior,
               help="thickness the slices span, mm"),
        Option("vl_form", "grid", "str", choices=VL_FORMS,
               help="free table, or a Bernstein polynomial in v·l per n·l texel"),
        Option("vl_degree", 2, "int", lo=1, hi=6, help="degree of the poly form in v·l"),
        Option("monotone", False, "bool", help="non-decreasing in n·l"),
        Option("smooth_nl", 0.3, "float", **_WEIGHT, help="smoothness weight along n·l"),
        Option("smooth_vl", 3.0, "float", **_WEIGHT, help="smoothness weight along v·l"),
        Option("smooth_t", 0.3, "float", **_WEIGHT, help="smoothness weight along thickness"),
        shadows_option(), BIAS_OPTION,
    ),
    build=vlut_term, tables=_tables, shader=_shader, engine=_engine,
    gl=lambda t: GLNeeds(depth_map=bool(t.options["slices"]), shadow_ties=t.options["shadows"]),
    nest={"wrap": Nesting(_from_wrap, exact=False, note=(
        "the table is sampled bilinearly in n.l, so the wrap function's kink at n.l = -w is cut "
        "across the texel interval around it (exact only when a texel sits on it, e.g. w = 0 "
        "with an odd n.l count)"))})
