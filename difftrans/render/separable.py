"""A blur kernel as a sum of *separable* components: J per-channel Gaussians, each blurred
horizontally then vertically and combined with per-channel weights — how a game runs a
diffusion kernel (texture-space diffusion's exported passes; separable screen-space blurs).

* ``gauss``: J = 1, σ_1c = the fitted σ_c — exact (a Gaussian is separable);
* ``gaussians``: J = N, σ_jc = √v_j for every channel, c_jc = the fitted weights — exact
  (d'Eon & Luebke, GPU Gems 3 ch. 14: each Gaussian separably, combined per channel);
* ``burley``: Burley's normalised diffusion is *not* separable, so it is approximated by the
  5-Gaussian fit below of the unit-d profile, scaled by the fitted d_c (σ_jc = s_j·d_c,
  c_jc = a_j); the fit matches Burley's radial energy CDF to 0.5 % (absolute) everywhere.

Taps sit on whole texels: σ in mm × texels per mm gives σ in texels, the taps reach
:data:`RADIUS_SIGMAS` σ (at most :data:`MAX_RADIUS` per side).

Conventions: NumPy, float64; σ in mm; weights per channel sum to 1 over the components.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["BURLEY_GAUSS_SIGMAS", "BURLEY_GAUSS_WEIGHTS", "RADIUS_SIGMAS", "MAX_RADIUS", "ladder_sigmas",
           "BlurKernel", "blur_kernel", "tap_radius", "burley_gauss_cdf_error"]

#: the unit-d Burley profile (e^{−r} + e^{−r/3})/(8πr) as Σ a_j G(s_j², r): standard deviations
#: s_j (in units of d) and weights a_j (sum 1), least-squares fitted to its radial CDF
BURLEY_GAUSS_SIGMAS = (0.03291012194052207, 0.19935453771947512, 0.6754281058541644,
                       1.8530125481645914, 4.680038924625351)
BURLEY_GAUSS_WEIGHTS = (0.03318336353087274, 0.1108588994523727, 0.2572016042018688,
                        0.36404999898210544, 0.23470613383278027)
RADIUS_SIGMAS = 4.0  # taps reach 4σ (the widest channel of a component)
MAX_RADIUS = 64  # taps per side at most


@dataclass(frozen=True)
class BlurKernel:
    """The exported kernel: ``sigma_mm`` [J, 3] per component and channel, ``weight`` [J, 3]
    (each column sums to 1), ``edge`` (dilate|normalize|none), ``exact`` (whether the
    components reproduce the fitted kernel exactly) and a note on what was approximated."""

    kind: str
    sigma_mm: np.ndarray
    weight: np.ndarray
    edge: str
    exact: bool
    note: str

    @property
    def components(self) -> int:
        return int(self.sigma_mm.shape[0])


def burley_gauss_cdf_error() -> float:
    """Largest absolute difference between the radial energy CDFs of the unit Burley profile and
    its exported Gaussian sum (r from 0 to 40 d)."""
    r = np.geomspace(1e-4, 40.0, 2000)
    burley = 1.0 - 0.25 * np.exp(-r) - 0.75 * np.exp(-r / 3.0)
    s = np.asarray(BURLEY_GAUSS_SIGMAS)
    a = np.asarray(BURLEY_GAUSS_WEIGHTS)
    gauss = (a * (1.0 - np.exp(-r[:, None] ** 2 / (2.0 * s**2)))).sum(1)
    return float(np.abs(gauss - burley).max())


def ladder_sigmas(blur_mm: float, n: int) -> np.ndarray:
    """[n] fixed blur widths σ_k = blur_mm · 2^k, mm (the ``ladder`` kernel's components)."""
    return float(blur_mm) * 2.0 ** np.arange(int(n), dtype=np.float64)


def blur_kernel(options: dict, params) -> BlurKernel:
    """The exported kernel of a TSD term (``options``: the term's options, ``params``: its NamedTuple)."""
    kind = options["kernel"]
    edge = options["edge"]
    if kind == "gauss":
        sig = np.asarray(params.sigma, np.float64)[None, :]
        return BlurKernel(kind, sig, np.ones((1, 3)), edge, True,
                          "one Gaussian per channel: separable, exact")
    if kind == "gaussians":
        v = np.asarray(params.variances, np.float64)
        w = np.asarray(params.weights, np.float64)
        sig = np.repeat(np.sqrt(v)[:, None], 3, axis=1)
        return BlurKernel(kind, sig, w, edge, True,
                          "sum of Gaussians (shared variances, per-channel weights): each Gaussian "
                          "separably, combined per channel; exact")
    if kind == "ladder":  # fixed widths, each read as its own light map (the learned network)
        sig = ladder_sigmas(options["blur_mm"], options["n_blur"])
        j = sig.size
        return BlurKernel(kind, np.repeat(sig[:, None], 3, axis=1), np.full((j, 3), 1.0 / j), edge, True,
                          "fixed Gaussian widths blur_mm x 2^k, each its own light map; exact")
    if kind == "burley":
        d = np.asarray(params.d, np.float64)
        s = np.asarray(BURLEY_GAUSS_SIGMAS)[:, None]
        a = np.asarray(BURLEY_GAUSS_WEIGHTS)
        return BlurKernel(kind, s * d[None, :], np.repeat(a[:, None], 3, axis=1), edge, False,
                          f"Burley normalised diffusion is not separable: exported as {len(a)} "
                          f"Gaussians fitted to the unit-d profile (radial CDF error "
                          f"{burley_gauss_cdf_error():.4f}), scaled by d per channel")
    raise ValueError(f"tsd kernel: cannot export {kind!r}.")


def tap_radius(sigma_mm_row, texels_per_mm: float) -> int:
    """Taps per side of one component, computed in float32 exactly as the shader does."""
    sig = np.asarray(sigma_mm_row, np.float32) * np.float32(texels_per_mm)
    return int(min(np.ceil(np.float32(RADIUS_SIGMAS) * np.float32(sig.max())), MAX_RADIUS))
