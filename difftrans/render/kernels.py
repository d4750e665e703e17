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

Texture-space Gaussian blurs use the spectrum of the Gaussian *sampled at the texel centres*
(the FFT of its normalised samples): the taps are its own positive samples, so sub-texel widths do
not ring (the bare continuous spectrum cut at Nyquist has negative lobes, ~1.5 % of an impulse at
σ = 0.4 texel). Burley's kernel is infinite at r = 0, so it has no point samples; it uses its
continuous spectrum, which rings a little when d is below about a texel.

Conventions: widths in the unit of the grid they act on (texels inside :func:`fft_blur`; the models
convert mm with the texel density); images ``[N, N, C]``, one kernel per channel.
"""

from __future__ import annotations

import jax.numpy as jnp

from .numerics import safe_div

__all__ = ["gaussian_response", "gaussians_response", "burley_response", "gaussian_profile",
           "gaussians_profile", "burley_profile", "burley_cdf", "fft_blur", "frequency_grid",
           "frequency_axes", "sampled_gaussian_response", "sampled_gaussians_response",
           "bessel_k0", "burley_line_profile", "gaussians_line_profile",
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


def frequency_axes(n: int, m: int | None = None):
    """(fy [2n, 1], fx [1, m+1]) frequencies (cycles per texel) of the padded rfft2 grid."""
    m = n if m is None else m
    return jnp.fft.fftfreq(2 * n)[:, None], jnp.fft.rfftfreq(2 * m)[None, :]


def _sampled_gauss_1d(sigma, length: int):
    """Real spectrum [length, ...] of a 1D Gaussian sampled at integer offsets on a periodic grid
    of ``length`` texels, taps normalised to sum 1 (``sigma`` [...] texels). The taps are the
    Gaussian's own positive samples, so the blur never rings; σ → 0 is exactly the identity."""
    k = jnp.arange(length, dtype=jnp.float32)
    dist = jnp.minimum(k, length - k)
    taps = jnp.exp(-(dist[:, None] ** 2) / (2.0 * jnp.reshape(sigma, (1, -1)) ** 2 + 1e-12))
    taps = taps / jnp.sum(taps, axis=0, keepdims=True)
    spec = jnp.real(jnp.fft.fft(taps, axis=0))  # symmetric taps: a real spectrum
    return spec.reshape((length,) + jnp.shape(sigma))


def sampled_gaussian_response(sigma, fy, fx):
    """[2N, M+1, C] spectrum of per-channel sampled Gaussians (σ [C] in texels) on the padded
    rfft2 grid whose frequencies are ``fy`` [2N, 1], ``fx`` [1, M+1]."""
    ny, nx = fy.shape[0], 2 * (fx.shape[1] - 1)
    hy = _sampled_gauss_1d(sigma, ny)  # [2N, C]
    hx = _sampled_gauss_1d(sigma, nx)[: fx.shape[1]]  # [M+1, C]
    return hy[:, None, :] * hx[None, :, :]


def sampled_gaussians_response(variances, weights, fy, fx):
    """[2N, M+1, C] spectrum of Σᵢ wᵢ (sampled Gaussian of variance vᵢ), v [n] texels², w [n, C]."""
    sd = jnp.sqrt(jnp.maximum(jnp.asarray(variances), 0.0))
    ny, nx = fy.shape[0], 2 * (fx.shape[1] - 1)
    hy = _sampled_gauss_1d(sd, ny)  # [2N, n]
    hx = _sampled_gauss_1d(sd, nx)[: fx.shape[1]]  # [M+1, n]
    return jnp.einsum("yn,xn,nc->yxc", hy, hx, weights)


def bessel_k0(x):
    """Modified Bessel function K0(x) for x > 0 (Abramowitz & Stegun 9.8.5–9.8.6, |ε| < 2e-7);
    K0 has a log singularity at 0, which the caller's quadrature must avoid."""
    from jax.scipy.special import i0

    x = jnp.asarray(x)
    small = x <= 2.0
    xs = jnp.where(small, jnp.maximum(x, 1e-30), 2.0)
    t2 = (xs / 2.0) ** 2
    k_small = (-jnp.log(xs / 2.0) * i0(xs) - 0.57721566 + t2 * (0.42278420 + t2 * (0.23069756 + t2 * (
        0.03488590 + t2 * (0.00262698 + t2 * (0.00010750 + t2 * 0.00000740))))))
    xl = jnp.where(small, 2.0, x)
    u = 2.0 / xl
    k_large = jnp.exp(-xl) / jnp.sqrt(xl) * (1.25331414 + u * (-0.07832358 + u * (0.02189568 + u * (
        -0.01062446 + u * (0.00587872 + u * (-0.00251540 + u * 0.00053208))))))
    return jnp.where(small, k_small, k_large)


def burley_line_profile(d, s):
    """The Burley profile integrated across a line: P(s) = ∫ R(√(s² + y²)) dy
    = [K0(s/d) + K0(s/3d)]/(4πd), which integrates to 1 over s ∈ ℝ (finite except a log at 0)."""
    return (bessel_k0(s / d) + bessel_k0(s / (3.0 * d))) / (4.0 * jnp.pi * d)


def gaussians_line_profile(variances, weights, s):
    """Σ wᵢ exp(−s²/2vᵢ)/√(2πvᵢ): a sum of Gaussians integrated across a line; s [...] -> [..., C]."""
    v = jnp.asarray(variances)
    if v.ndim == 1:
        v = v[:, None]
    g = jnp.exp(-(s[..., None, None] ** 2) / (2.0 * v)) / jnp.sqrt(2.0 * jnp.pi * v)
    return jnp.sum(weights * g, axis=-2)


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
