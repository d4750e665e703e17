"""Boundary optics shared by every model: dielectric Fresnel and GGX microfacet reflection.

For rough-dielectric scenes all models add the same specular term, with the scene's known η and
roughness (never fitted), so that scores compare the subsurface part fairly. The term matches
Mitsuba 3's ``roughdielectric`` reflection lobe: f = F(h·l) D(h) G₁(l) G₁(v) / (4 (n·l)(n·v)) with the
GGX distribution of roughness α and the separable Smith shadowing; radiance = E · f · (n·l).

Conventions: unit vectors [..., 3] pointing away from the surface; cosines clamped to [0, 1].
"""

from __future__ import annotations

import jax.numpy as jnp

from .numerics import dot, safe_div, safe_normalize, safe_sqrt

__all__ = ["fresnel_dielectric", "fresnel_transmittance", "ggx_d", "smith_g1", "ggx_reflection"]


def fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance for light arriving from outside (index 1) onto a medium of
    relative index ``eta`` ≥ 1, at incidence cosine ``cos_i`` ∈ [0, 1]."""
    c = jnp.clip(cos_i, 0.0, 1.0)
    sin_t2 = (1.0 - c * c) / (eta * eta)
    cos_t = safe_sqrt(1.0 - sin_t2)
    rs = safe_div(c - eta * cos_t, c + eta * cos_t)
    rp = safe_div(eta * c - cos_t, eta * c + cos_t)
    f = 0.5 * (rs * rs + rp * rp)
    # eta = 1 means no boundary: exactly no reflection
    return jnp.where(eta <= 1.0 + 1e-6, 0.0, jnp.clip(f, 0.0, 1.0))


def fresnel_transmittance(cos_i, eta):
    """1 − F: the share of light crossing the boundary."""
    return 1.0 - fresnel_dielectric(cos_i, eta)


def ggx_d(cos_h, alpha):
    """GGX normal distribution D(h) with roughness α, cos_h = n·h."""
    c2 = jnp.clip(cos_h, 0.0, 1.0) ** 2
    a2 = alpha * alpha
    denom = c2 * (a2 - 1.0) + 1.0
    return safe_div(a2, jnp.pi * denom * denom) * (cos_h > 0)


def smith_g1(cos_v, alpha):
    """Smith shadowing G₁ for GGX at direction cosine cos_v = n·v."""
    c = jnp.clip(cos_v, 1e-6, 1.0)
    tan2 = (1.0 - c * c) / (c * c)
    return 2.0 / (1.0 + jnp.sqrt(1.0 + alpha * alpha * tan2))


def ggx_reflection(n, l, v, eta, alpha):
    """Specular reflection factor f·(n·l) [..., 1] (multiply by the irradiance E for radiance)."""
    nl = dot(n, l)
    nv = dot(n, v)
    h = safe_normalize(l + v)
    nh = dot(n, h)
    hl = dot(h, l)
    f = fresnel_dielectric(hl, eta)
    val = f * ggx_d(nh, alpha) * smith_g1(nl, alpha) * smith_g1(nv, alpha)
    val = safe_div(val, 4.0 * nv)
    return jnp.where((nl > 0) & (nv > 0), val, 0.0)
