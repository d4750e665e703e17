"""Homogeneous scattering materials: Jensen et al. 2001 presets and the Mitsuba conversion.

Conventions: coefficients per RGB channel in mm⁻¹; the world is measured in millimetres, so
coefficients pass to Mitsuba unscaled. ``sigma_s_prime`` is the *reduced* scattering coefficient
σs′ = σs (1 − g).

Conversion to Mitsuba 3's ``homogeneous`` medium (which takes extinction σt and single-scattering
albedo α, with a phase function):

* isotropic phase (g = 0, the default): σs = σs′, σt = σs′ + σa, α = σs′ / σt. This is the
  *similarity relation*: a medium with (σs′, σa) and isotropic scattering has the same diffusion
  behaviour as one with σs = σs′/(1 − g) and Henyey–Greenstein phase g.
* anisotropic (g ≠ 0): σs = σs′ / (1 − g), σt = σs + σa, α = σs / σt, HG phase with that g.

Mitsuba's RGB parser only accepts values in [0, 1] for ``sigma_t``, so σt is passed normalised by
its largest channel and the medium's ``scale`` carries that maximum (see :meth:`Material.mitsuba_medium`).

Sources: Jensen, Marschner, Levoy, Hanrahan, "A Practical Model for Subsurface Light Transport",
SIGGRAPH 2001, Figure 5; the same table is pbrt-v3's ``SubsurfaceParameterTable`` (which lists the
chicken red σa as 0.015/0.018, used here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import FieldError

__all__ = ["Material", "JENSEN_PRESETS", "preset", "preset_names", "ETA_MAX", "SIGMA_T_MAX"]

#: Largest relative index of refraction a scene may give (material.eta, boundary.eta): no
#: transparent solid exceeds ~2.9 in the visible (diamond 2.42, rutile ~2.9), and the diffuse
#: Fresnel fit used by :attr:`Material.diffuse_albedo` (F_dr, Egan & Hilgeman 1979) reaches 1 —
#: an infinite A — just below η = 4.
ETA_MAX = 3.0
#: Largest extinction σt (mm⁻¹) a scene may give: a free path of 1 nm, molecular size, where
#: radiative transfer says nothing. (σt far below this, e.g. density 1e4 on a Jensen material, is
#: already impractical — a free path far below a pixel's footprint gives a black or unconverged
#: ground truth — and is left to the renderer to warn about.)
SIGMA_T_MAX = 1e6

# name: (σs′ RGB mm⁻¹, σa RGB mm⁻¹, η) — Jensen et al. 2001, Fig. 5.
_JENSEN: dict[str, tuple[tuple[float, float, float], tuple[float, float, float], float]] = {
    "skin1": ((0.74, 0.88, 1.01), (0.032, 0.17, 0.48), 1.3),
    "skin2": ((1.09, 1.59, 1.79), (0.013, 0.070, 0.145), 1.3),
    "marble": ((2.19, 2.62, 3.00), (0.0021, 0.0041, 0.0071), 1.5),
    "ketchup": ((0.18, 0.07, 0.03), (0.061, 0.97, 1.45), 1.3),
    "wholemilk": ((2.55, 3.21, 3.77), (0.0011, 0.0024, 0.014), 1.3),
    "skimmilk": ((0.70, 1.22, 1.90), (0.0014, 0.0025, 0.0142), 1.3),
    "apple": ((2.29, 2.39, 1.97), (0.0030, 0.0034, 0.046), 1.3),
    "potato": ((0.68, 0.70, 0.55), (0.0024, 0.0090, 0.12), 1.3),
    "chicken1": ((0.15, 0.21, 0.38), (0.015, 0.077, 0.19), 1.3),
    "chicken2": ((0.19, 0.25, 0.32), (0.018, 0.088, 0.20), 1.3),
    "cream": ((7.38, 5.47, 3.15), (0.0002, 0.0028, 0.0163), 1.3),
}


def _is_number(x) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool | np.bool_)


def _rgb(name: str, value, *, allow_zero: bool = True) -> tuple[float, float, float]:
    if isinstance(value, np.ndarray):
        ok = value.dtype.kind in "iuf"
    else:
        items = list(value) if isinstance(value, list | tuple) else [value]
        ok = all(_is_number(x) for x in items)
    if not ok:
        raise FieldError(f"material.{name}", f"expected 1 or 3 numbers (RGB, mm⁻¹), got {value!r}.")
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.repeat(arr, 3)
    if arr.size != 3:
        raise FieldError(f"material.{name}", f"expected 3 RGB values, got {arr.size}.")
    if not np.all(np.isfinite(arr)):
        raise FieldError(f"material.{name}", f"values must be finite, got {arr.tolist()}.")
    if np.any(arr < 0) or (not allow_zero and np.any(arr == 0)):
        bound = "> 0" if not allow_zero else ">= 0"
        raise FieldError(f"material.{name}", f"every channel must be {bound} (mm⁻¹), got {arr.tolist()}.")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class Material:
    """A homogeneous medium.

    Attributes:
        name: preset name or a user label.
        sigma_a: absorption coefficient σa, RGB, mm⁻¹ (≥ 0).
        sigma_s_prime: reduced scattering coefficient σs′, RGB, mm⁻¹ (≥ 0).
        eta: relative index of refraction of the boundary (≥ 1).
        g: Henyey–Greenstein anisotropy in (−1, 1); 0 = isotropic.
    """

    name: str
    sigma_a: tuple[float, float, float]
    sigma_s_prime: tuple[float, float, float]
    eta: float = 1.3
    g: float = 0.0
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "sigma_a", _rgb("sigma_a", self.sigma_a))
        object.__setattr__(self, "sigma_s_prime", _rgb("sigma_s_prime", self.sigma_s_prime))
        if not (_is_number(self.eta) and math.isfinite(self.eta)) or self.eta < 1.0:
            raise FieldError("material.eta", f"must be a finite number >= 1, got {self.eta!r}.")
        if not (_is_number(self.g) and math.isfinite(self.g)) or not -1.0 < self.g < 1.0:
            raise FieldError("material.g", f"must lie in (-1, 1), got {self.g!r}.")
        if max(self.sigma_t) <= 0:
            raise FieldError("material", "sigma_a + sigma_s_prime is zero in every channel; "
                             "the medium would be vacuum. Give a positive coefficient.")

    # ---- derived quantities, all RGB numpy arrays ------------------------------------------
    @property
    def sigma_s(self) -> np.ndarray:
        """Scattering coefficient σs = σs′/(1 − g), mm⁻¹."""
        return np.asarray(self.sigma_s_prime) / (1.0 - self.g)

    @property
    def sigma_t(self) -> np.ndarray:
        """Extinction σt = σs + σa, mm⁻¹ (with the phase function's g)."""
        return self.sigma_s + np.asarray(self.sigma_a)

    @property
    def albedo(self) -> np.ndarray:
        """Single-scattering albedo α = σs / σt (0 where σt = 0)."""
        st = self.sigma_t
        return np.divide(self.sigma_s, st, out=np.zeros(3), where=st > 0)

    @property
    def sigma_t_prime(self) -> np.ndarray:
        """Reduced extinction σt′ = σs′ + σa, mm⁻¹."""
        return np.asarray(self.sigma_s_prime) + np.asarray(self.sigma_a)

    @property
    def reduced_albedo(self) -> np.ndarray:
        """α′ = σs′ / σt′."""
        st = self.sigma_t_prime
        return np.divide(np.asarray(self.sigma_s_prime), st, out=np.zeros(3), where=st > 0)

    @property
    def sigma_tr(self) -> np.ndarray:
        """Effective transport coefficient σtr = sqrt(3 σa σt′), mm⁻¹ (diffusion theory)."""
        return np.sqrt(3.0 * np.asarray(self.sigma_a) * self.sigma_t_prime)

    @property
    def mean_free_path(self) -> np.ndarray:
        """Transport mean free path ℓ = 1/σt′, mm."""
        return 1.0 / np.maximum(self.sigma_t_prime, 1e-12)

    @property
    def diffuse_albedo(self) -> np.ndarray:
        """Total diffuse reflectance R_d of a semi-infinite slab from the dipole model,
        R_d = (α′/2)(1 + exp(−(4/3)A√(3(1−α′)))) exp(−√(3(1−α′))), with A = (1+F_dr)/(1−F_dr)
        from η (Jensen & Buhler 2002, eq. 2). Used for physically motivated initial guesses."""
        ap = self.reduced_albedo
        eta = self.eta
        fdr = -1.440 / eta**2 + 0.710 / eta + 0.668 + 0.0636 * eta
        a_b = (1 + fdr) / (1 - fdr)
        root = np.sqrt(3.0 * (1.0 - ap))
        return (ap / 2.0) * (1.0 + np.exp(-(4.0 / 3.0) * a_b * root)) * np.exp(-root)

    def mitsuba_medium(self) -> dict:
        """Mitsuba 3 ``homogeneous`` medium dict (world units are millimetres).

        σt is normalised to [0, 1] by its largest channel because Mitsuba's RGB parser rejects
        values above 1; ``scale`` multiplies it back.
        """
        st = self.sigma_t
        smax = float(st.max())
        phase = {"type": "isotropic"} if self.g == 0 else {"type": "hg", "g": float(self.g)}
        return {
            "type": "homogeneous",
            "sigma_t": {"type": "rgb", "value": [float(x) for x in st / smax]},
            "albedo": {"type": "rgb", "value": [float(x) for x in self.albedo]},
            "scale": smax,
            "phase": phase,
        }

    @staticmethod
    def from_mitsuba(name: str, sigma_t, albedo, scale: float, eta: float, g: float = 0.0) -> Material:
        """Inverse of :meth:`mitsuba_medium` (used to check the conversion round-trips)."""
        st = np.asarray(sigma_t, float) * scale
        alb = np.asarray(albedo, float)
        sigma_s = st * alb
        return Material(name, sigma_a=st - sigma_s, sigma_s_prime=sigma_s * (1 - g), eta=eta, g=g)

    def to_dict(self) -> dict:
        return {"name": self.name, "sigma_a": list(self.sigma_a),
                "sigma_s_prime": list(self.sigma_s_prime), "eta": self.eta, "g": self.g}


JENSEN_PRESETS: dict[str, Material] = {
    name: Material(name, sigma_a=sa, sigma_s_prime=ss, eta=eta)
    for name, (ss, sa, eta) in _JENSEN.items()
}


def preset_names() -> list[str]:
    return list(JENSEN_PRESETS)


def preset(name: str) -> Material:
    """A Jensen et al. 2001 material by name.

    Raises:
        FieldError: ``material.preset``, with the list of known names.
    """
    try:
        return JENSEN_PRESETS[name]
    except (KeyError, TypeError):  # TypeError: an unhashable name (a list from a TOML file)
        raise FieldError(
            "material.preset", f"unknown material {name!r}; choose one of {', '.join(JENSEN_PRESETS)} "
            "or give sigma_a and sigma_s_prime."
        ) from None
