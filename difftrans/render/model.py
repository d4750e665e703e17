"""What a model is: a sum of small shading *terms*, each with its parameters, constraints,
initial guess and the passes it needs; plus the shared per-sample light evaluation.

A :class:`Model` is a frozen record, ``image = model(params, buffers, light)`` is a pure function
of arrays (jit-able, differentiable in ``params``), and ``params`` is a dict ``{term name: term
params}`` of NamedTuples. Combinations (``combined`` = texture-space diffusion + depth-map
transmission) reuse the terms; no model copies another's code. Rough-dielectric scenes add the
same known GGX specular term to every model.

Conventions: images ``[H, W, 3]`` linear radiance (W·mm⁻²·sr⁻¹) after box-filtering the k×k
sub-samples; inside a term everything is per sub-sample ``[Hk, Wk, ...]``; lengths in mm.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..fit.transforms import count_params, to_constrained, to_unconstrained
from ..materials import Material
from . import shadowmap
from .buffers import Buffers, LightInput, resolve
from .lights import incident
from .numerics import dot
from .specular import ggx_reflection

#: default shadow-map depth bias, mm (objects here are ~10 mm; the thinnest slab is 1 mm)
SHADOW_BIAS = 0.1

__all__ = ["SHADOW_BIAS", "Prior", "Shading", "Term", "Model", "shade_inputs", "prior_from_scene"]


@dataclass(frozen=True)
class Prior:
    """Physical knowledge a model's initial guess may use.

    Attributes:
        material: the scene's medium.
        radius: bounding-sphere radius of the object, mm.
        thickness_scale: the thickness a ramp spans (0 … thickness_scale), mm.
    """

    material: Material
    radius: float = 10.0
    thickness_scale: float = 20.0

    @property
    def burley_d(self) -> np.ndarray:
        """Christensen–Burley shape parameter d = ℓ / s(A) per channel, mm (searchlight fit, with
        ℓ = 1/σt′ and A the dipole diffuse albedo)."""
        a = np.clip(self.material.diffuse_albedo, 1e-4, 0.999)
        s = 1.85 - a + 7.0 * np.abs(a - 0.8) ** 3
        return self.material.mean_free_path / s


def prior_from_scene(scene) -> Prior:
    _, r = scene.mesh.bounding_sphere
    return Prior(material=scene.material, radius=float(r), thickness_scale=float(2.0 * r))


#: lights rendered by one vectorised call inside :meth:`Model.render_lights` (the rest loop): the
#: gradient's sum over a longer light axis made XLA's CPU fusion 4-10× slower per light
LIGHT_BATCH = 4


class Shading(NamedTuple):
    """Per-sample light quantities shared by the terms of one evaluation.

    Attributes:
        mask: [Hk, Wk, 1] object coverage of each sample.
        wi: [Hk, Wk, 3] unit direction to the light.
        irradiance: [Hk, Wk, 3] irradiance on a surface facing the light, W/mm².
        n_dot_l: [Hk, Wk, 1] cosine between the shading normal and wi (signed).
    """

    mask: jax.Array
    wi: jax.Array
    irradiance: jax.Array
    n_dot_l: jax.Array


def shade_inputs(buffers: Buffers, light: LightInput) -> Shading:
    s = buffers.screen
    wi, e, _ = incident(light.light, s.position)
    return Shading(mask=s.mask[..., None], wi=wi, irradiance=e, n_dot_l=dot(s.normal, wi))


def front_visibility(buffers: Buffers, light: LightInput, bias: float, n_dot_l):
    """[Hk, Wk, 1] shadow-map visibility applied only where the surface faces the light (n·l > 0).

    Wrapped lighting (wrap, pre-integrated tables) deliberately lights points past the terminator,
    which a shadow map reports as self-occluded; games therefore let the shadow attenuate only
    the lit side. Occlusion by other geometry of the lit side (a torus's far ring, a solid) stays.
    """
    return jnp.where(n_dot_l > 0, screen_visibility(buffers, light, bias), 1.0)


def screen_visibility(buffers: Buffers, light: LightInput, bias: float):
    """[Hk, Wk, 1] shadow-map visibility of the screen samples (2×2 PCF)."""
    s = buffers.screen
    v = shadowmap.shadow_visibility(light.shadow_map, s.position, bias, normal=s.normal)
    return v[..., None]


@dataclass(frozen=True)
class Term:
    """One additive shading term.

    Attributes:
        name: key of its parameters in the model's params dict.
        init: Prior -> params (a NamedTuple of arrays), the physically motivated guess.
        constraints: params-shaped tree of :class:`~difftrans.fit.transforms.Constraint`.
        passes: the passes the term reads.
        render: (params, buffers, light, shading, aux) -> [Hk, Wk, 3] radiance.
        options: the term's static options (for reports and export).
        prepare: optional (params, buffers) -> aux, the light-independent work (kernel spectra,
            lookup tables), computed once per evaluation and shared by every light.
    """

    name: str
    init: Callable[[Prior], Any]
    constraints: Any
    passes: frozenset
    render: Callable
    options: dict = field(default_factory=dict)
    prepare: Callable | None = None


@dataclass(frozen=True)
class Model:
    """A real-time trick as a differentiable image function.

    Use ``model(params, buffers, light)`` for one light, :meth:`render_lights` for a stack.
    """

    name: str
    terms: tuple[Term, ...]
    options: dict = field(default_factory=dict)
    over_backdrop: bool = False  # fog: the image covers the backdrop, not only the object

    # ---- declared properties ---------------------------------------------------------------
    @property
    def passes(self) -> frozenset:
        out = frozenset({"screen"})
        for t in self.terms:
            out |= t.passes
        return out

    @property
    def constraints(self) -> dict:
        return {t.name: t.constraints for t in self.terms}

    def init(self, prior: Prior) -> dict:
        """The physically motivated initial parameters (constrained values)."""
        return {t.name: t.init(prior) for t in self.terms}

    def n_params(self, prior: Prior | None = None) -> int:
        from ..materials import preset

        return count_params(self.init(prior or Prior(preset("skin1"))))

    def random_init(self, key: jax.Array, prior: Prior, scale: float = 1.0) -> dict:
        """A random start: the initial guess perturbed by N(0, scale²) in unconstrained space."""
        u = to_unconstrained(self.constraints, self.init(prior))
        leaves, tree = jax.tree.flatten(u)
        keys = jax.random.split(key, len(leaves))
        noisy = [x + scale * jax.random.normal(k, jnp.shape(x)) for x, k in zip(leaves, keys, strict=True)]
        return to_constrained(self.constraints, jax.tree.unflatten(tree, noisy))

    # ---- evaluation ------------------------------------------------------------------------
    def prepare(self, params: dict, buffers: Buffers) -> dict:
        """Light-independent intermediate values of every term (see :attr:`Term.prepare`)."""
        return {t.name: t.prepare(params[t.name], buffers) for t in self.terms if t.prepare}

    def render_samples(self, params: dict, buffers: Buffers, light: LightInput, aux: dict | None = None):
        """[Hk, Wk, 3] radiance at every sub-sample, for one light."""
        if aux is None:
            aux = self.prepare(params, buffers)
        sh = shade_inputs(buffers, light)
        out = jnp.zeros(buffers.screen.position.shape[:-1] + (3,), jnp.float32)
        for t in self.terms:
            out = out + t.render(params[t.name], buffers, light, sh, aux.get(t.name))
        if buffers.specular:
            s = buffers.screen
            spec = ggx_reflection(s.normal, sh.wi, s.view, buffers.eta, buffers.roughness)
            out = out + sh.mask * spec * sh.irradiance
        return out

    def __call__(self, params: dict, buffers: Buffers, light: LightInput, aux: dict | None = None):
        """[H, W, 3] image for one light (box-filtered sub-samples)."""
        return resolve(self.render_samples(params, buffers, light, aux), buffers.screen.supersample)

    def render_lights(self, params: dict, buffers: Buffers, lights: LightInput):
        """[L, H, W, 3] images for a stack of L lights (the light-independent work once, then
        the lights in vectorised batches of :data:`LIGHT_BATCH`, ``lax.map``)."""
        aux = self.prepare(params, buffers)
        return jax.lax.map(lambda lt: self(params, buffers, lt, aux), lights, batch_size=LIGHT_BATCH)

    def describe(self) -> dict:
        return {"name": self.name, "options": dict(self.options),
                "terms": {t.name: dict(t.options) for t in self.terms},
                "passes": sorted(self.passes)}

    def _key(self) -> tuple:
        # every static choice that changes the traced function: the model's options and each
        # term's (these also hold values a prior set, e.g. kappa_max, that ``options`` may lack)
        def items(d):
            return tuple(sorted((k, str(v)) for k, v in d.items()))

        return (self.name, items(self.options), self.over_backdrop,
                tuple((t.name, items(t.options)) for t in self.terms))

    def __hash__(self):  # models are used as static jit arguments
        return hash(self._key())

    def __eq__(self, other):
        return isinstance(other, Model) and self._key() == other._key()
