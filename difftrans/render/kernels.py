"""Diffusion kernels and the FFT blur of texture-space diffusion.

Kernels are radially symmetric 2D profiles R(r) normalised to ∫ 2πr R(r) dr = 1 (energy kept; the
albedo scales it), given in closed form both in space (for export and tests) and as their 2D
Fourier transform H(ρ) (ρ in cycles per unit length). Blurring multiplies the image's FFT by H, so
the kernel is an exactly differentiable function of its width, a width of 0 is the identity
(H ≡ 1, no NaN), and cost does not grow with the width. Blurs run on a zero-padded 2N×2N grid so
nothing wraps around.

* Gaussian (the seed's per-channel blur), variance v = σ²:  G(v, r) = exp(−r²/2v)/(2πv),
  H = exp(−2π²vρ²).
* Sum of Gaussians (d'Eon & Luebke, GPU Gems 3 ch. 14): Σ wᵢ G(vᵢ, r), H = Σ wᵢ exp(−2π²vᵢρ²).
* Burley normalised diffusion (Christensen & Burley 2015): R(r) = (e^{−r/d} + e^{−r/3d})/(8πdr),
  H = ¼[1/√(1 + (2πρd)²) + 3/√(1 + (6πρd)²)] (the Hankel transform of e^{−ar}/r is
  2π/√(a² + (2πρ)²)).

Conventions: widths in the unit of the grid they act on (texels inside :func:`fft_blur`; the models
convert mm with the texel density); images ``[N, N, C]``, one kernel per channel.
"""

from __future__ import annotations

import jax.numpy as jnp

from .numerics import safe_div

__all__ = ["gaussian_response", "gaussians_response", "burley_response", "gaussian_profile",
           "gaussians_profile", "burley_profile", "burley_cdf", "fft_blur", "frequency_grid",
           "DEON_SKIN_VARIANCES", "DEON_SKIN_WEIGHTS"]

#: d'Eon & Luebke's six-Gaussian skin fit: variances in mm² and RGB weights (GPU Gems 3, ch. 14).
DEON_SKIN_VARIANCES = (0.0064, 0.0484, 0.187, 0.567, 1.99, 7.41)
DEON_SKIN_WEIGHTS = ((0.233, 0.455, 0.649), (0.100, 0.336, 0.344), (0.118, 0.198, 0.0),
                     (0.113, 0.007, 0.007), (0.358, 0.004, 0.0), (0.078, 0.0, 0.0))


def gaussian_response(sigma, rho):
    """H(ρ) of a unit Gaussian of standard deviation ``sigma`` (broadcasts)."""
    return jnp.exp(-2.0 * jnp.pi**2 * sigma**2 * rho**2)


def gaussians_response(variances, weights, rho):
    """H(ρ) of Σ wᵢ G(vᵢ); ``variances`` [n] or [n, C], ``weights`` [n, C] -> [..., C]."""
    v = jnp.asarray(variances)
    if v.ndim == 1:
        v = v[:, None]
    r2 = rho[..., None, None] ** 2  # [..., 1, 1]
    return jnp.sum(weights * jnp.exp(-2.0 * jnp.pi**2 * v * r2), axis=-2)


def burley_response(d, rho):
    """H(ρ) of the normalised Burley profile with shape parameter ``d``."""
    k = 2.0 * jnp.pi * rho * d
    return 0.25 * (jnp.reciprocal(jnp.sqrt(1.0 + k * k)) + 3.0 * jnp.reciprocal(jnp.sqrt(1.0 + 9.0 * k * k)))


def gaussian_profile(variance, r):
    """G(v, r) = exp(−r²/2v)/(2πv)."""
    return jnp.exp(-(r**2) / (2.0 * variance)) / (2.0 * jnp.pi * variance)


def gaussians_profile(variances, weights, r):
    """Σ wᵢ G(vᵢ, r): ``r`` [...] -> [..., C]."""
    v = jnp.asarray(variances)
    if v.ndim == 1:
        v = v[:, None]
    return jnp.sum(weights * gaussian_profile(v, r[..., None, None]), axis=-2)


def burley_profile(d, r):
    """R(r) = (e^{−r/d} + e^{−r/3d})/(8πdr) (integrates to 1 over the plane); 0 at r = 0 by
    convention (the 1/r singularity is integrable; use :func:`burley_cdf` for mass)."""
    return safe_div(jnp.exp(-r / d) + jnp.exp(-r / (3.0 * d)), 8.0 * jnp.pi * d * r)


def burley_cdf(d, r):
    """Fraction of the profile's energy within radius r: 1 − ¼e^{−r/d} − ¾e^{−r/3d}."""
    return 1.0 - 0.25 * jnp.exp(-r / d) - 0.75 * jnp.exp(-r / (3.0 * d))


def frequency_grid(n: int, m: int | None = None):
    """Radial frequency ρ [2n, m+1] (cycles per texel) of the padded rfft2 grid of an n×m image."""
    m = n if m is None else m
    fy = jnp.fft.fftfreq(2 * n)
    fx = jnp.fft.rfftfreq(2 * m)
    return jnp.sqrt(fy[:, None] ** 2 + fx[None, :] ** 2)


def fft_blur(image, response):
    """Convolve each channel of ``image`` [N, M, C] with a radially symmetric kernel.

    Args:
        image: [N, M, C] values (zero-padded to 2N × 2M internally).
        response: [2N, M+1, C] (or broadcastable) kernel frequency response on the padded rfft2
            grid, e.g. ``gaussian_response(sigma_texels, frequency_grid(N))[..., None]``.

    Returns:
        [N, M, C] blurred image.
    """
    n, m = image.shape[0], image.shape[1]
    spec = jnp.fft.rfft2(image, s=(2 * n, 2 * m), axes=(0, 1))
    out = jnp.fft.irfft2(spec * response, s=(2 * n, 2 * m), axes=(0, 1))
    return out[:n, :m]
