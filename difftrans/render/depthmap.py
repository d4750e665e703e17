"""Depth-map translucency (Hery; Green, GPU Gems ch. 16): light transmitted through the object,
with the thickness measured from the light's depth map as in shadow mapping.

For each shaded point p the thickness t is distance(light, p) − depth(proj p) − bias (the real
lookup: map resolution, bias and bilinear/nearest filtering are options), and the transmitted
radiance is L = (1/π) · E · T(t) · [Fresnel], added to a front-lit diffuse term (Lambert or wrap,
composed by the model). Transmission profiles T(t), per RGB channel:

* ``ramp``: a fitted colour ramp of K texels over t ∈ [0, t_max] (linear interpolation; clamped
  beyond; optionally constrained non-increasing, as physics demands);
* ``exp``: A · exp(−σ t);
* ``burley``: (A/4)(e^{−t/d} + 3e^{−t/3d}) (Christensen & Burley 2015; T(0) = A).

``fresnel`` multiplies by the Fresnel transmittances at the entry point (normal read from the map)
and at the exit towards the viewer, 1 − F(cos, η). ``thickness = "exact"`` swaps the map for the
ray-cast entry distance (no sampling error) and ``"inside"`` for the true in-medium length, so a
study can separate the technique's error from its sampling error.

Conventions: t and t_max in mm, σ in mm⁻¹, d in mm, E in W/mm², output [Hk, Wk, 3].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..fit.transforms import MonotoneDecreasing, Positive
from . import shadowmap
from .model import SHADOW_BIAS, Prior, Term
from .numerics import dot
from .ramps import ramp_lookup, ramp_positions
from .specular import fresnel_transmittance

__all__ = ["RampTransmission", "ExpTransmission", "BurleyTransmission", "transmission_term",
           "transmission_profile", "TRANSMISSION_PROFILES", "THICKNESS_SOURCES"]

TRANSMISSION_PROFILES = ("ramp", "exp", "burley")
THICKNESS_SOURCES = ("map", "exact", "inside")


class RampTransmission(NamedTuple):
    ramp: jax.Array  # [K, 3] transmittance at t_k = k·t_max/(K−1)


class ExpTransmission(NamedTuple):
    amplitude: jax.Array  # [3] T(0)
    sigma: jax.Array  # [3] extinction, mm⁻¹


class BurleyTransmission(NamedTuple):
    amplitude: jax.Array  # [3] A = T(0)
    d: jax.Array  # [3] shape parameter, mm


def transmission_profile(params, t, profile: str, t_max: float):
    """T(t) [..., 3] for thickness t [...] (mm)."""
    if profile == "ramp":
        return ramp_lookup(params.ramp, t, 0.0, t_max)
    tt = t[..., None]
    if profile == "exp":
        return params.amplitude * jnp.exp(-params.sigma * tt)
    if profile == "burley":
        d = params.d
        return 0.25 * params.amplitude * (jnp.exp(-tt / d) + 3.0 * jnp.exp(-tt / (3.0 * d)))
    raise ValueError(f"transmission profile: use one of {TRANSMISSION_PROFILES}, got {profile!r}.")


def _guess(prior: Prior, profile: str, ramp_size: int, t_max: float):
    m = prior.material
    # diffusion theory: transmitted flux falls as exp(−σ_tr t)
    sig = np.maximum(m.sigma_tr, 1e-3)
    # front-lit points have t ≈ 0 and already get the diffuse term, so T(0) starts small
    amp = np.clip(0.1 * m.reduced_albedo, 0.01, 0.9)
    if profile == "ramp":
        t = np.asarray(ramp_positions(ramp_size, 0.0, t_max))[:, None]
        return RampTransmission(jnp.asarray(np.maximum(amp * np.exp(-sig * t), 1e-4), jnp.float32))
    if profile == "exp":
        return ExpTransmission(jnp.asarray(amp, jnp.float32), jnp.asarray(sig, jnp.float32))
    return BurleyTransmission(jnp.asarray(amp, jnp.float32),
                              jnp.asarray(np.maximum(1.0 / sig, 1e-2), jnp.float32))


def _thickness(buffers, light, source: str, bias: float, filtering: str):
    p = buffers.screen.position
    if source == "map":
        return shadowmap.depth_thickness(light.depth_map, p, bias, filtering)
    if source == "exact":
        return light.exact.entry_thickness
    return light.exact.inside_length


def transmission_term(profile: str = "ramp", ramp_size: int = 8, t_max: float | None = None,
                      monotone: bool = True, fresnel: bool = False, bias: float = SHADOW_BIAS,
                      filtering: str = "bilinear", thickness: str = "map",
                      name: str = "transmission") -> Term:
    """The depth-map transmission term.

    Args:
        profile: ``ramp``, ``exp`` or ``burley``.
        ramp_size: K ramp texels (``ramp``).
        t_max: thickness the ramp spans, mm (None: the object's diameter, set by the model
            factory from the scene).
        monotone: constrain the ramp to be non-increasing in t.
        fresnel: Fresnel transmittance at entry and exit.
        bias: depth bias subtracted from the thickness, mm.
        filtering: ``bilinear`` or ``nearest`` depth-map sampling.
        thickness: ``map`` (the technique), ``exact`` (ray-cast entry distance) or ``inside``
            (true in-medium length).
    """
    if profile not in TRANSMISSION_PROFILES:
        raise ValueError(f"transmission profile: use one of {TRANSMISSION_PROFILES}, got {profile!r}.")
    if thickness not in THICKNESS_SOURCES:
        raise ValueError(f"thickness: use one of {THICKNESS_SOURCES}, got {thickness!r}.")
    if filtering not in ("bilinear", "nearest"):
        raise ValueError(f"filtering: use 'bilinear' or 'nearest', got {filtering!r}.")
    if profile == "ramp" and ramp_size < 1:
        raise ValueError(f"ramp_size: need >= 1 texel, got {ramp_size}.")
    t_max = float(t_max if t_max is not None else 20.0)
    passes = {"depth_map"} if thickness == "map" else {"exact"}
    if profile == "ramp":
        cons = RampTransmission(MonotoneDecreasing() if monotone else Positive())
    elif profile == "exp":
        cons = ExpTransmission(Positive(), Positive())
    else:
        cons = BurleyTransmission(Positive(), Positive(floor=1e-3))

    def render(p, buffers, light, sh, aux=None):
        t = _thickness(buffers, light, thickness, bias, filtering)
        trans = transmission_profile(p, t, profile, t_max)
        if fresnel:
            s = buffers.screen
            if thickness == "map":
                n_in = shadowmap.entry_normal(light.depth_map, s.position)
            else:  # without a map, the exit normal flipped is the best local guess
                n_in = -s.normal
            t_in = fresnel_transmittance(jnp.abs(dot(n_in, sh.wi)), buffers.eta)
            t_out = fresnel_transmittance(jnp.abs(dot(s.normal, s.view)), buffers.eta)
            trans = trans * t_in * t_out
        return sh.mask * trans * sh.irradiance / jnp.pi

    return Term(name=name, init=lambda prior: _guess(prior, profile, ramp_size, t_max),
                constraints=cons, render=render, passes=frozenset(passes),
                options={"profile": profile, "ramp_size": ramp_size if profile == "ramp" else 0,
                         "t_max": t_max, "monotone": monotone, "fresnel": fresnel, "bias": bias,
                         "filtering": filtering, "thickness": thickness})
