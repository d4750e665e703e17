"""Volume fog from view-ray thickness (Green, GDC 2004; Hoffman & Preetham's scattering form).

The thickness t along each camera ray (Σ back − Σ front depths, clamped at opaque surfaces) drives
L = L₀ · F_ex(t) + L_in(t), with L₀ the radiance behind the fog (the backdrop layer, rendered by
Mitsuba without the volume) and the in-scattered light proportional to the light's irradiance E at
the middle of the fog segment. Forms:

* ``physical``: F_ex = exp(−σ t), L_in = E · β · (1 − exp(−σ t)) (single scattering of a uniformly
  lit homogeneous slab; σ extinction mm⁻¹, β in-scatter colour sr⁻¹);
* ``ramp``: F_ex and L_in/E are fitted K-texel ramps over t ∈ [0, t_max] (F_ex non-increasing
  in (0, 1], L_in non-decreasing);
* ``ramp_add``: the seed's simplest form, L = L₀ + E · ramp(t): a colour ramp blended additively.

Pixels whose first hit is not the fog show L₀ unchanged. Zero thickness returns the backdrop.
Conventions: t, t_max in mm; E in W/mm²; images [Hk, Wk, 3].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..fit.transforms import MonotoneDecreasing, MonotoneIncreasing, Positive
from .lights import incident
from .model import Prior, Term
from .ramps import ramp_lookup, ramp_positions

__all__ = ["PhysicalFog", "RampFog", "AdditiveFog", "fog_term", "FOG_FORMS"]

FOG_FORMS = ("physical", "ramp", "ramp_add")


class PhysicalFog(NamedTuple):
    sigma: jax.Array  # [3] extinction σ, mm⁻¹
    inscatter: jax.Array  # [3] β, in-scattered radiance per unit irradiance, sr⁻¹


class RampFog(NamedTuple):
    extinction: jax.Array  # [K, 3] F_ex(t_k)
    inscatter: jax.Array  # [K, 3] L_in(t_k)/E


class AdditiveFog(NamedTuple):
    ramp: jax.Array  # [K, 3] added radiance per unit irradiance


def _guess(prior: Prior, form: str, k: int, t_max: float):
    m = prior.material
    sig = np.maximum(m.sigma_t, 1e-4)
    beta = np.clip(m.albedo, 0.0, 1.0) / (4.0 * np.pi)  # isotropic phase function
    if form == "physical":
        return PhysicalFog(jnp.asarray(sig, jnp.float32), jnp.asarray(np.maximum(beta, 1e-4), jnp.float32))
    t = np.asarray(ramp_positions(k, 0.0, t_max))[:, None]
    lin = np.maximum(beta * (1.0 - np.exp(-sig * t)), 1e-5)
    if form == "ramp":
        return RampFog(jnp.asarray(np.clip(np.exp(-sig * t), 1e-4, 0.999), jnp.float32),
                       jnp.asarray(lin, jnp.float32))
    return AdditiveFog(jnp.asarray(lin, jnp.float32))


def fog_term(form: str = "physical", ramp_size: int = 8, t_max: float | None = None,
             name: str = "fog") -> Term:
    """The volume-fog term (it draws the whole image, backdrop included)."""
    if form not in FOG_FORMS:
        raise ValueError(f"fog form: use one of {FOG_FORMS}, got {form!r}.")
    if form != "physical" and ramp_size < 1:
        raise ValueError(f"ramp_size: need >= 1 texel, got {ramp_size}.")
    t_max = float(t_max if t_max is not None else 30.0)
    if form == "physical":
        cons = PhysicalFog(Positive(), Positive())
    elif form == "ramp":
        cons = RampFog(MonotoneDecreasing(unit=True), MonotoneIncreasing())
    else:
        cons = AdditiveFog(Positive())

    def render(p, buffers, light, sh, aux=None):
        vt = buffers.view_thickness
        s = buffers.screen
        t = vt.thickness * vt.valid
        l0 = light.backdrop
        # irradiance at the middle of the fog segment along the view ray
        mid = s.position - s.view * (0.5 * t[..., None])
        _, e, _ = incident(light.light, mid)
        if form == "physical":
            att = jnp.exp(-p.sigma * t[..., None])
            fogged = l0 * att + e * p.inscatter * (1.0 - att)
        elif form == "ramp":
            fogged = l0 * ramp_lookup(p.extinction, t, 0.0, t_max) + e * ramp_lookup(p.inscatter, t, 0.0, t_max)
        else:
            fogged = l0 + e * ramp_lookup(p.ramp, t, 0.0, t_max)
        # no fog on the ray (or an unpaired, invalid one): the backdrop, whatever the ramps' t = 0
        # texels hold (the physical form gives it by itself)
        return jnp.where((sh.mask > 0) & (t[..., None] > 0), fogged, l0)

    return Term(name=name, init=lambda prior: _guess(prior, form, ramp_size, t_max), constraints=cons,
                render=render, passes=frozenset({"view_thickness", "backdrop"}),
                options={"form": form, "ramp_size": ramp_size if form != "physical" else 0,
                         "t_max": t_max})
