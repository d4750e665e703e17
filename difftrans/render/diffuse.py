"""Front-lit diffuse terms: Lambert (the "no diffusion" baseline) and wrap lighting.

* Lambert: L = (albedo/π) · E · max(n·l, 0) · V (V: shadow-map visibility when ``shadows``).
* Wrap (the seed's lighting-function trick), with a **per-channel** wrap w_rgb (the colour shift):
  ``wrap``:   L = (albedo/π) · E · max((n·l + w)/(1 + w), 0)
  ``energy``: L = (albedo/π) · E · max((n·l + w)/(1 + w)², 0) (energy-normalised: the cosine-
  weighted integral over the sphere of directions equals Lambert's for every w)
  ``baked``:  L = (1/π) · E · ramp(n·l), a K-texel RGB ramp over n·l ∈ [−1, 1] (the "bake the
  function into a texture" variant; albedo folded in, non-decreasing in n·l).
  w = 0 is exactly Lambert; w = 1 lights the whole sphere. With ``shadows`` the shadow map
  attenuates only the side facing the light (n·l > 0): the wrapped zone past the terminator is
  what the trick adds, and a shadow map would report it as self-occluded.

Conventions: albedo and wrap in [0, 1] per RGB channel; E in W/mm²; output [Hk, Wk, 3] radiance.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..fit.transforms import MonotoneIncreasing, Unit
from .model import SHADOW_BIAS, Prior, Term, front_visibility, screen_visibility
from .ramps import ramp_lookup, ramp_positions

__all__ = ["AlbedoParams", "WrapParams", "RampParams", "lambert_term", "wrap_term",
           "wrap_function", "WRAP_VARIANTS"]

WRAP_VARIANTS = ("wrap", "energy", "baked")


class AlbedoParams(NamedTuple):
    albedo: jax.Array  # [3] diffuse albedo in (0, 1)


class WrapParams(NamedTuple):
    albedo: jax.Array  # [3] in (0, 1)
    wrap: jax.Array  # [3] per-channel wrap w in (0, 1)


class RampParams(NamedTuple):
    ramp: jax.Array  # [K, 3] baked lighting function values (albedo folded in), ≥ 0


def wrap_function(n_dot_l, wrap, variant: str = "wrap"):
    """The wrap lighting function f(n·l; w) (broadcasts n·l [..., 1] against w [3])."""
    if variant == "wrap":
        return jnp.maximum((n_dot_l + wrap) / (1.0 + wrap), 0.0)
    if variant == "energy":
        return jnp.maximum((n_dot_l + wrap) / (1.0 + wrap) ** 2, 0.0)
    raise ValueError(f"wrap variant: use one of {WRAP_VARIANTS}, got {variant!r}.")


def _albedo_guess(prior: Prior) -> jnp.ndarray:
    return jnp.asarray(np.clip(prior.material.diffuse_albedo, 0.02, 0.98), jnp.float32)


def _wrap_guess(prior: Prior) -> jnp.ndarray:
    # light spreads about a few Burley d beyond the terminator: w grows with d / radius
    return jnp.asarray(np.clip(3.0 * prior.burley_d / prior.radius, 0.02, 0.95), jnp.float32)


def lambert_term(shadows: bool = True, bias: float = SHADOW_BIAS, name: str = "lambert") -> Term:
    """Lambert diffuse with an RGB albedo (and shadow-map self-shadowing when ``shadows``)."""

    def render(p: AlbedoParams, buffers, light, sh, aux=None):
        vis = screen_visibility(buffers, light, bias) if shadows else 1.0
        return sh.mask * (p.albedo / jnp.pi) * sh.irradiance * jnp.maximum(sh.n_dot_l, 0.0) * vis

    return Term(name=name, init=lambda prior: AlbedoParams(_albedo_guess(prior)),
                constraints=AlbedoParams(Unit()), render=render,
                passes=frozenset({"shadow_map"} if shadows else set()),
                options={"shadows": shadows, "bias": bias})


def wrap_term(variant: str = "wrap", ramp_size: int = 16, shadows: bool = True,
              bias: float = SHADOW_BIAS, name: str = "wrap") -> Term:
    """Wrap lighting with a per-channel wrap (``wrap``/``energy``) or a baked RGB ramp (``baked``)."""
    if variant not in WRAP_VARIANTS:
        raise ValueError(f"wrap variant: use one of {WRAP_VARIANTS}, got {variant!r}.")
    if variant == "baked" and ramp_size < 2:
        raise ValueError(f"ramp_size: a baked wrap ramp needs >= 2 texels, got {ramp_size}.")
    passes = frozenset({"shadow_map"} if shadows else set())

    if variant == "baked":
        def init(prior):
            x = ramp_positions(ramp_size, -1.0, 1.0)[:, None]
            f = wrap_function(x, _wrap_guess(prior), "wrap") * _albedo_guess(prior)
            return RampParams(jnp.maximum(f, 1e-3))

        def render(p: RampParams, buffers, light, sh, aux=None):
            vis = front_visibility(buffers, light, bias, sh.n_dot_l) if shadows else 1.0
            f = ramp_lookup(p.ramp, sh.n_dot_l[..., 0], -1.0, 1.0)
            return sh.mask * f / jnp.pi * sh.irradiance * vis

        return Term(name=name, init=init, constraints=RampParams(MonotoneIncreasing()),
                    render=render, passes=passes,
                    options={"variant": variant, "ramp_size": ramp_size, "shadows": shadows,
                             "bias": bias})

    def render(p: WrapParams, buffers, light, sh, aux=None):
        vis = front_visibility(buffers, light, bias, sh.n_dot_l) if shadows else 1.0
        f = wrap_function(sh.n_dot_l, p.wrap, variant)
        return sh.mask * (p.albedo / jnp.pi) * sh.irradiance * f * vis

    return Term(name=name, init=lambda prior: WrapParams(_albedo_guess(prior), _wrap_guess(prior)),
                constraints=WrapParams(Unit(), Unit()), render=render, passes=passes,
                options={"variant": variant, "shadows": shadows, "bias": bias})
