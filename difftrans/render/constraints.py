"""Constraint transforms: map unconstrained reals to valid parameter values and back.

Every model parameter leaf carries one :class:`Constraint`. The fitter optimises unconstrained
values ``u`` and the model sees ``forward(u)``, so any real-valued optimiser step stays valid
(positivity, [0, 1], monotone ramps, weights on a simplex). ``inverse`` maps an initial guess to
``u``; ``inverse(forward(u)) == u`` up to float error wherever the transform is injective.

All transforms are elementwise over the leaf except the ramp and simplex transforms, which act
along a declared axis (axis 0: the ramp's texels / the mixture's components).

**Box coordinates** (what the bound-constrained optimisers move, :mod:`difftrans.fit.optimize`):
each constraint also maps its values *linearly* to coordinates ``z`` with elementwise bounds
``lo ≤ z ≤ hi`` (:meth:`Constraint.box`, :meth:`Constraint.to_box`, :meth:`Constraint.from_box`):
a positive value or one in (lo, hi) is its own coordinate, a monotone ramp is the cumulative sum
of non-negative steps. A bound is reachable (an amplitude exactly 0 switches a term off, so a
family contains its parent, :mod:`difftrans.render.nesting`), and the image stays linear in the
coordinates wherever it is linear in the values (ramp knots, table entries, colours), so a
Gauss–Newton step solves those exactly. A constraint that is not a box in any linear coordinates
(the simplex) keeps its unconstrained transform with infinite bounds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from .numerics import logit, softplus_inverse

__all__ = ["Constraint", "Real", "Positive", "Unit", "Bounded", "MonotoneDecreasing",
           "MonotoneIncreasing", "Simplex", "to_constrained", "to_unconstrained", "count_params",
           "to_box", "from_box", "box_bounds"]


@dataclass(frozen=True)
class Constraint:
    """Base class: the identity (unconstrained real)."""

    def forward(self, u):
        return u

    def inverse(self, x):
        return jnp.asarray(x, jnp.float32)

    def describe(self) -> str:
        return "real"

    # ---- box coordinates (see the module docstring) -------------------------------------------
    def box(self, shape) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) float32 arrays of ``shape``: the bounds of the box coordinates."""
        return (np.full(shape, -np.inf, np.float32), np.full(shape, np.inf, np.float32))

    def to_box(self, x):
        """Box coordinates of the values ``x`` (inside the bounds)."""
        return jnp.asarray(x, jnp.float32)

    def from_box(self, z):
        """Values from box coordinates (linear in ``z`` except for :class:`Simplex`)."""
        return z

    def check(self, x) -> str | None:
        """Why a stored value (NumPy) is not one this constraint produces, or None."""
        x = np.asarray(x, np.float64)
        if not np.all(np.isfinite(x)):
            return f"non-finite value(s) {x.tolist()}."
        return self._check(x)

    def _check(self, x) -> str | None:
        return None


class Real(Constraint):
    pass


@dataclass(frozen=True)
class Positive(Constraint):
    """x = softplus(u) + floor > floor (widths, coefficients, intensities)."""

    floor: float = 0.0

    def forward(self, u):
        return jax.nn.softplus(u) + self.floor

    def inverse(self, x):
        return softplus_inverse(jnp.maximum(jnp.asarray(x, jnp.float32) - self.floor, 1e-6))

    def describe(self) -> str:
        return f"> {self.floor}"

    def box(self, shape):
        return (np.full(shape, self.floor, np.float32), np.full(shape, np.inf, np.float32))

    def to_box(self, x):
        return jnp.maximum(jnp.asarray(x, jnp.float32), self.floor)

    def _check(self, x):
        if np.any(x < 0):
            return f"values must be >= 0, got min {x.min():g}."
        if self.floor > 0 and np.any(x <= 0):
            return f"a width must be > 0, got min {x.min():g}."
        return None


@dataclass(frozen=True)
class Bounded(Constraint):
    """x = lo + (hi − lo)·sigmoid(u) in (lo, hi)."""

    lo: float = 0.0
    hi: float = 1.0

    def forward(self, u):
        return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(u)

    def inverse(self, x):
        return logit((jnp.asarray(x, jnp.float32) - self.lo) / (self.hi - self.lo))

    def describe(self) -> str:
        return f"in ({self.lo}, {self.hi})"

    def box(self, shape):
        return (np.full(shape, self.lo, np.float32), np.full(shape, self.hi, np.float32))

    def to_box(self, x):
        return jnp.clip(jnp.asarray(x, jnp.float32), self.lo, self.hi)

    def _check(self, x):
        if np.any(x < self.lo):
            return f"values must be >= {self.lo}, got min {x.min():g}."
        if np.any(x > self.hi):
            return f"values must be <= {self.hi}, got max {x.max():g}."
        return None


@dataclass(frozen=True)
class Unit(Bounded):
    """x in (0, 1) (albedos, wrap values, mix weights)."""

    lo: float = 0.0
    hi: float = 1.0


#: a stored ramp step against the ramp's direction is round-off up to this share of its largest value
MONOTONE_TOL = 1e-6


def _monotone_problem(x, rising: bool) -> str | None:
    """Why ``x`` is not monotone along axis 0 (beyond float32 round-off of a stored ramp), or None."""
    if x.shape[0] < 2:
        return None
    step = np.diff(x, axis=0) * (1.0 if rising else -1.0)
    worst = float(step.min())
    if worst < -MONOTONE_TOL * max(float(np.abs(x).max()), 1e-30):
        k = int(np.unravel_index(int(np.argmin(step)), step.shape)[0])
        return (f"values must {'rise' if rising else 'fall'} along axis 0 (a monotone ramp), but "
                f"entry {k + 1} {'falls' if rising else 'rises'} by {abs(worst):g} from entry {k}.")
    return None


@dataclass(frozen=True)
class MonotoneDecreasing(Constraint):
    """A positive ramp falling along axis 0: x₀ = softplus(u₀)·scale, xₖ = xₖ₋₁·sigmoid(uₖ)
    (transmittance falls with thickness). ``unit`` bounds x₀ to (0, 1) instead."""

    unit: bool = False

    def forward(self, u):
        first = jax.nn.sigmoid(u[:1]) if self.unit else jax.nn.softplus(u[:1])
        ratios = jax.nn.sigmoid(u[1:])
        return jnp.cumprod(jnp.concatenate([first, ratios], axis=0), axis=0)

    def inverse(self, x):
        x = jnp.maximum(jnp.asarray(x, jnp.float32), 1e-6)
        first = logit(x[:1]) if self.unit else softplus_inverse(x[:1])
        ratios = jnp.clip(x[1:] / x[:-1], 1e-6, 1 - 1e-6)
        return jnp.concatenate([first, logit(ratios)], axis=0)

    def describe(self) -> str:
        return "positive, non-increasing along axis 0" + (", ≤ 1" if self.unit else "")

    # box coordinates: the steps z_k = x_k − x_{k+1} ≥ 0 (z_last = x_last), x = reverse cumsum;
    # with ``unit`` the first value's bound Σ z ≤ 1 is not a box: the unconstrained transform
    def box(self, shape):
        if self.unit:
            return super().box(shape)
        return (np.zeros(shape, np.float32), np.full(shape, np.inf, np.float32))

    def to_box(self, x):
        if self.unit:
            return self.inverse(x)
        x = jax.lax.cummin(jnp.maximum(jnp.asarray(x, jnp.float32), 0.0), axis=0)
        return jnp.concatenate([x[:-1] - x[1:], x[-1:]], axis=0)

    def from_box(self, z):
        if self.unit:
            return self.forward(z)
        return jnp.flip(jnp.cumsum(jnp.flip(z, 0), axis=0), 0)

    def _check(self, x):
        if np.any(x < 0):
            return f"values must be >= 0, got min {x.min():g}."
        if self.unit and x.shape[0] and np.any(x[0] > 1.0 + 1e-6):
            return f"the first value must be <= 1, got max {x[0].max():g}."
        return _monotone_problem(x, rising=False)


@dataclass(frozen=True)
class MonotoneIncreasing(Constraint):
    """A non-negative ramp rising along axis 0: x = cumsum(softplus(u)) (baked wrap ramps)."""

    def forward(self, u):
        return jnp.cumsum(jax.nn.softplus(u), axis=0)

    def inverse(self, x):
        x = jnp.asarray(x, jnp.float32)
        steps = jnp.concatenate([x[:1], x[1:] - x[:-1]], axis=0)
        return softplus_inverse(jnp.maximum(steps, 1e-6))

    def describe(self) -> str:
        return "non-negative, non-decreasing along axis 0"

    # box coordinates: the steps z_0 = x_0, z_k = x_k − x_{k−1} ≥ 0; x = cumsum
    def box(self, shape):
        return (np.zeros(shape, np.float32), np.full(shape, np.inf, np.float32))

    def to_box(self, x):
        x = jax.lax.cummax(jnp.maximum(jnp.asarray(x, jnp.float32), 0.0), axis=0)
        return jnp.concatenate([x[:1], x[1:] - x[:-1]], axis=0)

    def from_box(self, z):
        return jnp.cumsum(z, axis=0)

    def _check(self, x):
        if np.any(x < 0):
            return f"values must be >= 0, got min {x.min():g}."
        return _monotone_problem(x, rising=True)


@dataclass(frozen=True)
class Simplex(Constraint):
    """Weights on the simplex along axis 0 (softmax): each column sums to 1 (energy-conserving
    mixtures such as the sum-of-Gaussians weights per channel)."""

    def forward(self, u):
        return jax.nn.softmax(u, axis=0)

    def inverse(self, x):
        x = jnp.maximum(jnp.asarray(x, jnp.float32), 1e-6)
        lx = jnp.log(x)
        return lx - jnp.mean(lx, axis=0, keepdims=True)

    def describe(self) -> str:
        return "simplex along axis 0 (sums to 1)"

    # not a box in linear coordinates: the softmax logits, unbounded
    def to_box(self, x):
        return self.inverse(x)

    def from_box(self, z):
        return self.forward(z)

    def _check(self, x):
        if np.any(x < 0):
            return f"values must be >= 0, got min {x.min():g}."
        if x.size and not np.allclose(x.sum(axis=0), 1.0, atol=1e-3):
            return (f"mixture weights must sum to 1 along axis 0, got "
                    f"{np.round(x.sum(axis=0), 6).tolist()}.")
        return None


def _is_constraint(x) -> bool:
    return isinstance(x, Constraint)


def to_constrained(constraints, u):
    """Apply each leaf's forward transform (``constraints`` has the structure of the params)."""
    return jax.tree.map(lambda c, x: c.forward(x), constraints, u, is_leaf=_is_constraint)


def to_unconstrained(constraints, x):
    """Apply each leaf's inverse transform."""
    return jax.tree.map(lambda c, v: c.inverse(v), constraints, x, is_leaf=_is_constraint)


def to_box(constraints, x):
    """Each leaf's box coordinates (see the module docstring)."""
    return jax.tree.map(lambda c, v: c.to_box(v), constraints, x, is_leaf=_is_constraint)


def from_box(constraints, z):
    """Each leaf's values from its box coordinates."""
    return jax.tree.map(lambda c, v: c.from_box(v), constraints, z, is_leaf=_is_constraint)


def box_bounds(constraints, shapes) -> tuple:
    """(lo, hi): pytrees of float32 bounds with the structure of the parameters (``shapes``: the
    parameter pytree or its shapes)."""
    lo = jax.tree.map(lambda c, v: c.box(jnp.shape(v))[0], constraints, shapes, is_leaf=_is_constraint)
    hi = jax.tree.map(lambda c, v: c.box(jnp.shape(v))[1], constraints, shapes, is_leaf=_is_constraint)
    return lo, hi


def count_params(params) -> int:
    """Number of scalar parameters in a pytree."""
    return int(sum(math.prod(jnp.shape(leaf)) for leaf in jax.tree.leaves(params)))
