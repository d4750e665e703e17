"""What a shading term and a term kind are: the unit of extension.

A **term kind** (``lambert``, ``wrap``, ``transmission``, …) is declared once, in the module that
implements it, as a :class:`TermKind` constant: its options (typed, with ranges and defaults,
:class:`Option`), a factory that builds a :class:`Term` from validated options, and its export
hooks (shader emitter, lookup tables, engine mapping, what the GL check binds). The table of kinds
by name is :data:`difftrans.render.registry.KINDS`, built from those constants (no registration
on import). A term carries its kind (:attr:`Term.spec`), so nothing outside the kind dispatches on
a kind's name: export, bench, study and the GL check ask ``term.spec`` for its hooks.

A **term** is one configured instance, a record of pure functions in the manner of optax's
``GradientTransformation``:

* ``params``: a NamedTuple of :class:`Param` (shape, constraint, unit, meaning, table axes) with
  the structure of the term's parameter pytree, so shapes and constraints are known without
  calling ``init``;
* ``passes``: the passes it reads (:data:`difftrans.passes.PASSES`);
* ``init(prior)``: the physically motivated guess, a NamedTuple of arrays;
* ``render(params, buffers, light, shading, aux)``: [Hk, Wk, 3] radiance of one light at every
  sub-sample, a pure function of arrays;
* ``prepare(params, buffers)`` (optional): light-independent work shared by every light;
* ``post(params, buffers, image, aux)`` (optional): a **screen-space stage** over the term's whole
  [Hk, Wk, 3] frame for one light (e.g. a separable screen-space blur), applied to the term's
  own output before the terms are summed; differentiable and batched over lights like ``render``;
* ``linear``: whether the image is jointly linear in the term's box coordinates (tables, ramps,
  an albedo: checked by the tests for every term that says so);
* ``penalty(params)`` (optional): a regulariser as a residual vector ``r``; the fitter adds Σ r²
  to the loss (least-squares optimisers append ``r`` to the image residuals) — e.g. the
  smoothness of a lookup table; its weights are the term's options, so a weight is part of the
  term's identity and can be chosen by cross-validation like any option.

A term's identity (hash, equality, the jit cache) is its structure: kind, params key and
options — never its closures, which are a pure function of those.

Conventions: option values are plain Python (int, float, bool, str, tuples of ints); a parameter
shape is a tuple of ints (a zero-size axis marks a switched-off parameter).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp

from ..errors import FieldError, InputError
from .constraints import Constraint

__all__ = ["Option", "Axis", "Param", "GLPost", "GLNeeds", "Nesting", "Term", "TermKind", "freeze"]

_TYPES = ("int", "float", "bool", "str", "int_pair")


@dataclass(frozen=True)
class Option:
    """One static option of a term kind (or of a model).

    Attributes:
        name: the key (``-o name=value`` on the command line).
        default: the value when not given (for ``prior`` options: when no prior is known).
        type: ``int``, ``float``, ``bool``, ``str`` or ``int_pair`` (two whole numbers).
        choices: the allowed values of a ``str`` option.
        lo, hi: inclusive bounds of a number (each element of an ``int_pair``).
        help: one line for the CLI and the README.
        prior: Prior -> value, a scene-scale default used when a prior is given.
    """

    name: str
    default: Any
    type: str
    choices: tuple = ()
    lo: float | None = None
    hi: float | None = None
    help: str = ""
    prior: Callable | None = None

    def __post_init__(self):
        if self.type not in _TYPES:
            raise ValueError(f"option {self.name}: type must be one of {_TYPES}, got {self.type!r}.")

    def describe(self) -> str:
        """``name`` plus its type, range or choices and default, for help texts."""
        if self.choices:
            what = "|".join(self.choices)
        elif self.type == "bool":
            what = "true|false"
        else:
            rng = f" {_num(self.lo)}..{_num(self.hi)}" if self.lo is not None and self.hi is not None else ""
            what = self.type + rng
        return f"{self.name}={what} (default {self.default!r}{', scene-scaled' if self.prior else ''})"

    def parse(self, value):
        """The validated value; ``ValueError`` starting with the option name otherwise.

        Accepts what a JSON parser gives for ``-o key=value`` (numbers, booleans, strings, lists):
        ``ramp_size=2.5``, ``ramp_size="abc"``, ``shadows="maybe"`` are refused, ``1.0`` for an
        int is accepted only when it is whole (JSON round trips), never rounded.
        """
        n = self.name
        if self.type == "bool":
            if isinstance(value, bool):
                return value
            raise FieldError(n, f"expected true or false, got {value!r}.")
        if self.type == "str":
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise FieldError(n, f"use one of {', '.join(self.choices)}, got {value!r}.")
            return value
        if self.type == "int_pair":
            if not isinstance(value, list | tuple) or len(value) != 2:
                raise FieldError(n, f"expected two whole numbers, e.g. [16, 8], got {value!r}.")
            return tuple(self._number(v, int, f"{n}[{i}]") for i, v in enumerate(value))
        return self._number(value, int if self.type == "int" else float, n)

    def _number(self, value, typ, n):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FieldError(n, f"expected {'a whole number' if typ is int else 'a number'}"
                             f"{self._range()}, got {value!r}.")
        if not math.isfinite(value):
            raise FieldError(n, f"expected a finite number{self._range()}, got {value!r}.")
        if typ is int:
            if float(value) != int(value):
                raise FieldError(n, f"expected a whole number{self._range()}, got {value!r}.")
            value = int(value)
        else:
            value = float(value)
        if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
            raise FieldError(n, f"must be in{self._range()}, got {value!r}.")
        return value

    def _range(self) -> str:
        if self.lo is None and self.hi is None:
            return ""
        lo = "-inf" if self.lo is None else _num(self.lo)
        hi = "inf" if self.hi is None else _num(self.hi)
        return f" {lo}..{hi}"


def _num(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


@dataclass(frozen=True)
class Axis:
    """One axis of a lookup table: the shaded quantity it indexes, its unit and the [lo, hi] its
    K texels span (texel k at lo + k·(hi − lo)/(K − 1), clamped beyond; see :mod:`.ramps`)."""

    quantity: str
    unit: str
    lo: float
    hi: float

    def describe(self, texels: int) -> dict:
        return {"quantity": self.quantity, "unit": self.unit, "range": [self.lo, self.hi],
                "texels": texels,
                "coord": f"(clamp((x - {self.lo!r}) / ({self.hi!r} - {self.lo!r}), 0, 1) * "
                         f"({texels} - 1) + 0.5) / {texels}"}


@dataclass(frozen=True)
class Param:
    """One parameter leaf of a term.

    Attributes:
        shape: array shape (e.g. (3,) per RGB channel, (K, 3) a ramp).
        constraint: how the optimiser's unconstrained value maps to a valid one.
        unit: physical unit (``mm``, ``1/mm``, ``mm^2``, ``1/sr``, ``unitless``).
        meaning: one line, for reports, engine.json and shader comments.
        axes: for a lookup table, the quantity each leading axis spans (exported as a texture).
    """

    shape: tuple
    constraint: Constraint
    unit: str = "unitless"
    meaning: str = ""
    axes: tuple = ()


def _is_param(x) -> bool:
    return isinstance(x, Param)


@dataclass(frozen=True)
class GLPost:
    """A term's screen-space post passes as the GL harness (and a game) runs them: the term's own
    output ``dt_term_<name>`` is drawn into a float target (it is not part of ``dt_shade``), then
    each entry point in turn, ``$f3 entry($i2 pixel)``, reads the previous target through the
    sampler ``input`` and writes the next; the last target is added to the frame.

    Attributes:
        entries: the pass entry points, in order (e.g. a horizontal and a vertical blur).
        input: the sampler each pass reads the previous target from.
        depth: the sampler of the screen's depth target (r: linear view depth along the camera
            axis, mm; g: 1 on the object, 0 elsewhere), or "" when the passes read none.
        focal: the uniform taking the focal length of the target in pixels, or "".
    """

    entries: tuple
    input: str
    depth: str = ""
    focal: str = ""


@dataclass(frozen=True)
class GLNeeds:
    """What the exported shader of a term needs bound, and which comparisons the GL check must
    treat as ties (see :mod:`difftrans.export.glcheck`).

    Attributes:
        depth_map: the translucency depth map (``dt_depth_*``).
        depth_normal: its entry normals.
        shadow_ties: the screen pass compares the shadow map at the shaded samples (a comparison
            within a tie tolerance may flip between two float implementations).
        nearest_depth_ties: nearest-filtered depth taps (a tap on a texel boundary may flip).
        texture_space: the term reads a blurred atlas light map made by its own atlas passes
            (texture-space diffusion's ``dt_tsd_texel`` / ``dt_tsd_blur_h`` / ``dt_tsd_blur_v``).
        game_options: term options a game's shader implies (the JAX reference of the GL check is
            the term rebuilt with these, e.g. ray-cast thickness → the depth map).
        screen_post: the term's screen-space post passes (:class:`GLPost`; its ``post`` stage),
            None for a term drawn straight into the frame.
        entry_uv: the depth map's entry-point atlas uv (``dt_depth_uv``: a translucent shadow
            map).
        component_maps: the screen pass also reads one blurred light map per kernel component
            (``dt_tsd_comp<j>``, made by the ``dt_tsd_component`` atlas pass).
    """

    depth_map: bool = False
    depth_normal: bool = False
    shadow_ties: bool = False
    nearest_depth_ties: bool = False
    texture_space: bool = False
    game_options: Mapping = field(default_factory=dict)
    screen_post: GLPost | None = None
    entry_uv: bool = False
    component_maps: bool = False


def freeze(v):
    """A hashable, order-independent form of an option value (dicts, lists, arrays)."""
    if isinstance(v, Mapping):
        return tuple(sorted((k, freeze(x)) for k, x in v.items()))
    if isinstance(v, list | tuple):
        return tuple(freeze(x) for x in v)
    if hasattr(v, "tolist"):
        return freeze(v.tolist())
    return v


@dataclass(frozen=True, eq=False)
class Term:
    """One configured shading term (see the module docstring)."""

    #: the term's kind (its options and hooks); ``kind`` is its name
    spec: TermKind
    name: str
    params: Any  # NamedTuple of Param
    init: Callable
    render: Callable
    passes: frozenset
    options: dict = field(default_factory=dict)
    prepare: Callable | None = None
    post: Callable | None = None
    penalty: Callable | None = None
    #: the validated options the kind's factory was called with (for :meth:`rebuild`; ``options``
    #: is the canonical record, irrelevant options zeroed, which is the term's identity)
    settings: dict = field(default_factory=dict)
    #: the term's image is jointly linear in its parameters' box coordinates
    #: (:meth:`~difftrans.render.constraints.Constraint.to_box`), so a model of such terms is
    #: image = A·z + b exactly and is fitted with one Jacobian (:mod:`difftrans.fit.linear`)
    linear: bool = False
    #: (buffers, light) -> pytree: per-light work that does not depend on the parameters (e.g.
    #: fixed-width blurs of the light map), computed once per fit by
    #: :meth:`~difftrans.render.model.Model.with_light_cache` and read back from
    #: ``light.cached[term.cache_key]`` by the term's ``render`` (which computes it itself when absent)
    light_cache: Callable | None = None
    #: the depth bias (mm) of the shadow-map visibility the term reads at the screen samples
    #: (:func:`~difftrans.render.model.screen_visibility`), None when it reads none: declared so
    #: that a fit computes each light's visibility once (:meth:`~difftrans.render.model.Model.
    #: with_light_cache`), not at every evaluation (90 % of wrap's render at a 32² fit view)
    shadow_bias: float | None = None

    @property
    def cache_key(self) -> str:
        """The term's key in :attr:`~difftrans.render.buffers.LightInput.cached`."""
        return f"{self.kind}:{self.name}:{hash(self.key) & 0xFFFFFFFF:08x}"

    def cached(self, light, buffers):
        """This term's per-light cache for ``light`` (:attr:`light_cache`): the stored one, or
        computed now."""
        if light.cached is not None and self.cache_key in light.cached:
            return light.cached[self.cache_key]
        return self.light_cache(buffers, light)

    @property
    def kind(self) -> str:
        """The kind's name (part of the term's identity)."""
        return self.spec.name

    @property
    def constraints(self):
        """The params-shaped tree of :class:`~difftrans.render.constraints.Constraint`."""
        return jax.tree.map(lambda p: p.constraint, self.params, is_leaf=_is_param)

    def shapes(self):
        """The params-shaped tree of ``jax.ShapeDtypeStruct`` (float32)."""
        return jax.tree.map(lambda p: jax.ShapeDtypeStruct(tuple(p.shape), jnp.float32),
                            self.params, is_leaf=_is_param)

    def fields(self) -> dict[str, Param]:
        """{field name: Param} in declaration order."""
        return dict(self.params._asdict())

    def rebuild(self, **options) -> Term:
        """The same kind with some options changed (everything else as it was built)."""
        return self.spec.make(name=self.name, **(dict(self.settings or self.options) | options))

    @property
    def key(self) -> tuple:
        return (self.kind, self.name, freeze(self.options))

    def __repr__(self) -> str:
        return f"Term({self.kind}:{self.name}, {dict(self.options)})"

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, Term) and self.key == other.key


@dataclass(frozen=True)
class Nesting:
    """How a term takes over a simpler (parent) term's image: ``make(term, parent_term,
    parent_params)`` returns this term's parameters at which it renders what ``parent_term`` renders
    with ``parent_params`` (wrap with w = 0 is Lambert; a two-sided wrap with no back colour is
    wrap).

    Attributes:
        make: (term, parent term, parent params) -> this term's params (constrained values).
        exact: the two images agree to float precision; False: only approximately (``note`` says
            why, e.g. a table sampled bilinearly between texels cannot bend exactly at n·l = 0).
        note: one line for reports when not exact.
    """

    make: Callable
    exact: bool = True
    note: str = ""


@dataclass(frozen=True)
class TermKind:
    """A registered kind of term: options, factory and export hooks.

    Attributes:
        name: the kind's id (also the default params key of its terms).
        summary: one line for the README's model table.
        source: the paper or engine shader it follows.
        options: its :class:`Option` specs.
        build: (name, **options) -> :class:`Term`, called with every option validated.
        over_backdrop: the term draws the whole frame (fog), not only the object.
        shader: (builder, term, params) -> None, appends the term's shader code (see
            :mod:`difftrans.export.shaders` for the builder's interface).
        tables: (term, params) -> list of lookup tables; None: one per :class:`Param` with axes.
        engine: (term, params) -> (engine.json entries, list of what does not map).
        gl: term -> :class:`GLNeeds`.
        nest: {parent term kind: :class:`Nesting`}: how a term of this kind reproduces a term of
            the parent kind (the fitter's warm start from a fitted parent model, see
            :mod:`difftrans.render.nesting`).
        off: (term, prior) -> params at which the term renders zero everywhere (an added term
            switched off, e.g. depth-map transmission with a zero ramp); None: it cannot be.
    """

    name: str
    summary: str
    source: str
    options: tuple
    build: Callable
    over_backdrop: bool = False
    shader: Callable | None = None
    tables: Callable | None = None
    engine: Callable | None = None
    gl: Callable = field(default=lambda term: GLNeeds())
    nest: Mapping = field(default_factory=dict)
    off: Callable | None = None

    def option(self, name: str) -> Option:
        for o in self.options:
            if o.name == name:
                return o
        raise KeyError(name)

    def resolve(self, given: Mapping, prior=None) -> dict:
        """Every option of the kind: the given ones validated, the rest defaulted (scene-scaled
        from ``prior`` where the option says so).

        Raises:
            ValueError: unknown option or a bad value; the message names it.
        """
        known = {o.name for o in self.options}
        unknown = set(given) - known
        if unknown:
            raise InputError(f"term {self.name}: unknown option(s) {', '.join(sorted(unknown))}; "
                             f"allowed: {', '.join(sorted(known))}.")
        out = {}
        for o in self.options:
            if o.name in given:
                out[o.name] = o.parse(given[o.name])
            elif o.prior is not None and prior is not None:
                out[o.name] = o.parse(o.prior(prior))
            else:
                out[o.name] = o.default
        return out

    def make(self, prior=None, name: str | None = None, **options) -> Term:
        """A term of this kind from (possibly partial) options."""
        settings = self.resolve(options, prior)
        term = self.build(name=name or self.name, **settings)
        if term.spec is not self:
            raise ValueError(f"term kind {self.name}: its factory built a {term.kind!r} term.")
        return dataclasses.replace(term, settings=settings)
