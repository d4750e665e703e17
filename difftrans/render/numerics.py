"""Gradient-safe numerics shared by every JAX model.

Each helper avoids a NaN or infinite *gradient* at a point where the forward value is fine or
irrelevant (JAX differentiates both branches of ``jnp.where``, so guarding only the output is not
enough: the argument itself must be made safe first — the "double where" trick).
All functions are elementwise, jit/vmap-safe and take arrays of any shape.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["safe_div", "safe_sqrt", "safe_log", "safe_norm", "safe_normalize", "dot",
           "saturate", "smoothstep", "softplus_inverse", "logit"]

_TINY = 1e-12


def safe_div(a, b, eps: float = _TINY):
    """a / b, with 0 where |b| <= eps (keeps d/db finite at b = 0)."""
    ok = jnp.abs(b) > eps
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def safe_sqrt(x, eps: float = _TINY):
    """sqrt(max(x, 0)); gradient 0 below eps instead of inf at 0 (sqrt'(0) = inf)."""
    ok = x > eps
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, x, 1.0)), 0.0)


def safe_log(x, eps: float = _TINY):
    """log(max(x, eps)); finite value and gradient at x <= 0 (log(0) = -inf)."""
    return jnp.log(jnp.maximum(x, eps))


def dot(a, b):
    """Dot product over the last axis, keeping it (shape [..., 1])."""
    return jnp.sum(a * b, axis=-1, keepdims=True)


def safe_norm(v, eps: float = _TINY):
    """|v| over the last axis (kept); gradient 0 at v = 0 instead of NaN."""
    return safe_sqrt(jnp.sum(v * v, axis=-1, keepdims=True), eps)


def safe_normalize(v, eps: float = _TINY):
    """v / |v| over the last axis; the zero vector maps to zero (empty G-buffer pixels)."""
    return safe_div(v, safe_norm(v, eps), eps)


def saturate(x):
    return jnp.clip(x, 0.0, 1.0)


def smoothstep(e0, e1, x):
    t = saturate(safe_div(x - e0, e1 - e0))
    return t * t * (3.0 - 2.0 * t)


def softplus_inverse(y):
    """x with softplus(x) = y for y > 0 (stable for large y: softplus(x) ≈ x)."""
    y = jnp.asarray(y)
    return jnp.where(y > 20.0, y, jnp.log(jnp.expm1(jnp.maximum(y, 1e-12))))


def logit(p, eps: float = 1e-6):
    """Inverse of the logistic sigmoid, clamped to (eps, 1 - eps)."""
    p = jnp.clip(p, eps, 1.0 - eps)
    return jnp.log(p) - jnp.log1p(-p)

