"""Guard against a miscompiling jaxlib: every model relies on jit(vmap(...)) over lights.

jaxlib 0.10.2 on x86 CPUs returned wrong values for batch index >= 2 of exactly this pattern
(a vector times a keepdims reduction of it); pyproject.toml excludes that release. If this test
fails after an upgrade, pin jaxlib to a release where it passes.
"""

import jax
import jax.numpy as jnp
import numpy as np


def test_jit_vmap_broadcast_times_reduction_matches_numpy():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(64, 64, 3)).astype(np.float32) * 10
    n = rng.normal(size=(64, 64, 3)).astype(np.float32)
    pos = rng.normal(size=(6, 3)).astype(np.float32) * 50

    def f(lp):
        v = lp - p
        return v * jnp.sum(n * v, -1, keepdims=True)

    ref = np.stack([(q - p) * np.sum(n * (q - p), -1, keepdims=True) for q in pos])
    got = np.asarray(jax.jit(jax.vmap(f))(jnp.asarray(pos)))
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-2)
