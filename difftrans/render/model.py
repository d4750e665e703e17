"""What a model is: a sum of shading *terms* (:mod:`difftrans.render.term`), plus the shared
per-sample light evaluation and the physical prior the initial guesses read.

A :class:`Model` is a frozen record, ``image = model(params, buffers, light)`` is a pure function
of arrays (jit-able, differentiable in ``params``), and ``params`` is a dict ``{term name: term
params}`` of NamedTuples. Combinations (``combined`` = texture-space diffusion + depth-map
transmission) reuse the terms; no model copies another's code. A term may add a screen-space
``post`` stage over its own frame (applied before the terms are summed). Rough-dielectric scenes
add the same known GGX specular term to every model.

Conventions: images ``[H, W, 3]`` linear radiance (W·mm⁻²·sr⁻¹) after box-filtering the k×k
sub-samples; inside a term everything is per sub-sample ``[Hk, Wk, ...]``; lengths in mm.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..materials import Material
from . import shadowmap
from .buffers import Buffers, LightInput, resolve
from .constraints import count_params, to_constrained, to_unconstrained
from .lights import incident
from .numerics import dot
from .specular import ggx_reflection
from .term import Term

#: default shadow-map depth bias, mm (objects here are ~10 mm; the thinnest slab is 1 mm)
SHADOW_BIAS = 0.1

__all__ = ["SHADOW_BIAS", "LIGHT_BATCH", "Prior", "Shading", "Term", "Model", "shade_inputs",
           "prior_from_scene", "front_visibility", "screen_visibility", "visibility_key"]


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


def visibility_key(bias: float) -> str:
    """The key of the screen visibility at ``bias`` in :attr:`~.buffers.LightInput.cached`."""
    return f"screen visibility:{float(bias)!r}"


def screen_visibility(buffers: Buffers, light: LightInput, bias: float):
    """[Hk, Wk, 1] shadow-map visibility of the screen samples (2×2 PCF): the light's cached
    one when :meth:`Model.with_light_cache` stored it (a term declares its bias as
    :attr:`~.term.Term.shadow_bias`), else computed now."""
    if light.cached is not None and visibility_key(bias) in light.cached:
        return light.cached[visibility_key(bias)]
    return _screen_visibility(buffers, light, bias)


def _screen_visibility(buffers: Buffers, light: LightInput, bias: float):
    s = buffers.screen
    v = shadowmap.shadow_visibility(light.shadow_map, s.position, bias, normal=s.normal)
    return v[..., None]


@dataclass(frozen=True, eq=False)
class Model:
    """A real-time trick as a differentiable image function: a sum of :class:`~.term.Term` s.

    Use ``model(params, buffers, light)`` for one light, :meth:`render_lights` for a stack.
    ``params`` is ``{term name: NamedTuple of arrays}``. A model's identity (hash, equality, the
    jit cache) is its structure: its terms' kinds, names and options.
    """

    name: str
    terms: tuple[Term, ...]
    options: dict = field(default_factory=dict)

    # ---- declared properties ---------------------------------------------------------------
    @property
    def over_backdrop(self) -> bool:
        """Whether the image covers the backdrop (fog), not only the object."""
        return any(t.spec.over_backdrop for t in self.terms)

    @property
    def passes(self) -> frozenset:
        out = frozenset({"screen"})
        for t in self.terms:
            out |= t.passes
        return out

    @property
    def linear(self) -> bool:
        """The image is linear in the box coordinates of every parameter (plus a constant: a
        rough dielectric's fixed specular lobe): every term is :attr:`~.term.Term.linear`."""
        return all(t.linear for t in self.terms)

    @property
    def constraints(self) -> dict:
        return {t.name: t.constraints for t in self.terms}

    def shapes(self) -> dict:
        """``{term: NamedTuple of jax.ShapeDtypeStruct}``, without calling ``init``."""
        return {t.name: t.shapes() for t in self.terms}

    def init(self, prior: Prior) -> dict:
        """The physically motivated initial parameters (constrained values)."""
        return {t.name: t.init(prior) for t in self.terms}

    def n_params(self, prior: Prior | None = None) -> int:
        """Number of scalar parameters (from the declared shapes; ``prior`` is not needed)."""
        return count_params(self.shapes())

    def random_init(self, key: jax.Array, prior: Prior, scale: float = 1.0) -> dict:
        """A random start: the initial guess perturbed by N(0, scale²) in unconstrained space."""
        u = to_unconstrained(self.constraints, self.init(prior))
        leaves, tree = jax.tree.flatten(u)
        keys = jax.random.split(key, len(leaves))
        noisy = [x + scale * jax.random.normal(k, jnp.shape(x)) for x, k in zip(leaves, keys, strict=True)]
        return to_constrained(self.constraints, jax.tree.unflatten(tree, noisy))

    def term(self, name: str) -> Term:
        for t in self.terms:
            if t.name == name:
                return t
        raise KeyError(name)

    def with_terms(self, terms) -> Model:
        """The same model with its terms replaced (e.g. :meth:`Term.rebuild` with a game's
        options)."""
        return Model(self.name, tuple(terms), dict(self.options))

    def penalty_residuals(self, params: dict):
        """The terms' regulariser residuals, concatenated ([0] when none declares one)."""
        parts = [jnp.zeros((0,), jnp.float32)]
        parts += [t.penalty(params[t.name]) for t in self.terms if t.penalty is not None]
        return jnp.concatenate(parts)

    def penalty(self, params: dict):
        """Σ of the terms' regularisers, the sum of squares of :meth:`penalty_residuals` (0.0 when
        none declares one): the fitter adds it to the loss."""
        r = self.penalty_residuals(params)
        return jnp.sum(r * r)

    @property
    def shadow_biases(self) -> tuple:
        """The distinct depth biases of the screen visibilities the terms read, sorted."""
        return tuple(sorted({float(t.shadow_bias) for t in self.terms if t.shadow_bias is not None}))

    @property
    def light_cached(self) -> bool:
        """Some term has per-light work that does not depend on its parameters
        (:attr:`~.term.Term.light_cache`, or a screen visibility: :attr:`~.term.Term.shadow_bias`)."""
        return any(t.light_cache is not None for t in self.terms) or bool(self.shadow_biases)

    @property
    def light_cache_key(self) -> tuple:
        """What :meth:`with_light_cache` stores (the caching terms' keys and the biases)."""
        return (tuple(sorted(t.cache_key for t in self.terms if t.light_cache is not None)),
                self.shadow_biases)

    def with_light_cache(self, buffers: Buffers, lights: LightInput) -> LightInput:
        """The stacked ``lights`` with every caching term's per-light results and the screen
        visibility at every declared bias stored in ``lights.cached`` (computed once here, read
        by every later evaluation: a fit's steps render the same lights hundreds of times).
        Unchanged when nothing caches."""
        if not self.light_cached:
            return lights
        terms = tuple(t for t in self.terms if t.light_cache is not None)
        fresh = _light_cache_fn(terms, self.shadow_biases)(buffers, lights)
        return dataclasses.replace(lights, cached={**(lights.cached or {}), **fresh})

    # ---- evaluation ------------------------------------------------------------------------
    def prepare(self, params: dict, buffers: Buffers) -> dict:
        """Light-independent intermediate values of every term (see :attr:`Term.prepare`)."""
        return {t.name: t.prepare(params[t.name], buffers) for t in self.terms if t.prepare}

    def render_samples(self, params: dict, buffers: Buffers, light: LightInput, aux: dict | None = None):
        """[Hk, Wk, 3] radiance at every sub-sample, for one light (each term's screen-space
        ``post`` stage applied to its own output, then the terms summed, then the boundary's
        specular lobe)."""
        if aux is None:
            aux = self.prepare(params, buffers)
        sh = shade_inputs(buffers, light)
        out = jnp.zeros(buffers.screen.position.shape[:-1] + (3,), jnp.float32)
        for t in self.terms:
            img = t.render(params[t.name], buffers, light, sh, aux.get(t.name))
            if t.post is not None:
                img = t.post(params[t.name], buffers, img, aux.get(t.name))
            out = out + img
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
                "kinds": {t.name: t.kind for t in self.terms},
                "passes": sorted(self.passes)}

    def __repr__(self) -> str:
        return f"Model({self.name}, {list(self.terms)})"

    @property
    def key(self) -> tuple:
        """The static structure that determines the traced function."""
        return tuple(t.key for t in self.terms)

    def __hash__(self):  # models are used as static jit arguments
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, Model) and self.key == other.key


@functools.lru_cache(maxsize=64)
def _light_cache_fn(terms: tuple, biases: tuple = ()):
    """The jitted per-light cache of ``terms`` and the screen visibilities at ``biases`` over a
    stack of lights (one compile per term set)."""
    def run(buffers, lights):
        out = {t.cache_key: jax.lax.map(lambda lt, t=t: t.light_cache(buffers, lt), lights,
                                        batch_size=LIGHT_BATCH) for t in terms}
        for b in biases:
            out[visibility_key(b)] = jax.lax.map(lambda lt, b=b: _screen_visibility(buffers, lt, b),
                                                 lights, batch_size=LIGHT_BATCH)
        return out
    return jax.jit(run)
