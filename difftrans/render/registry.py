"""The named models (``--model NAME``) as data: each is a list of term kinds with the options
that reach them, plus its place in ``auto``'s candidate list.

A :class:`ModelSpec` maps a model name to :class:`Use` entries (one term each: its kind, its
params key, which model options reach it, possibly only when another option picks it). The model's
options are derived from its terms' kinds (their types, ranges and defaults,
:class:`~difftrans.render.term.Option`), so ``-o ramp_size=abc`` is refused before any work; the
CLI help, the README's model table (:func:`models_markdown`), :func:`model_options` and the
``auto`` candidates (:func:`candidate_specs`) are all read from :data:`MODELS`.

``make_model(name, prior, **options)``: ``prior`` (from :func:`~difftrans.render.model.
prior_from_scene`) sets scene-scale defaults (ramp thickness range, curvature range), which are
recorded in ``model.options`` so that ``make_model(name, **model.options)`` rebuilds the same
model without a prior. Unknown options and bad values are errors naming them.

The term kinds by name, :data:`KINDS`, are built here from the kind modules' constants (nothing
registers itself on import). Adding a model: its term kind(s) in their own module (see
docs/architecture.md), the module imported below with its constant in :data:`KINDS`, and one
:class:`ModelSpec` in :data:`MODELS`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from ..errors import FieldError, InputError
from . import (
    depthmap,
    diffuse,
    filament,
    fog,
    hdrp,
    learned,
    localthickness,
    marched,
    painted,
    preintegrated,
    ssss,
    transmittance,
    tsd,
    tsd_tsm,
    twosided,
    viewlut,
)
from .model import Model, Prior
from .term import Option, TermKind

__all__ = ["KINDS", "kind", "kinds", "parent_model", "SceneKind", "SCENE_KINDS", "scene_kind",
           "baseline_model", "Use", "ModelSpec", "Candidate", "MODELS", "MODEL_NAMES", "make_model",
           "model_options", "parse_model_options", "option_strings", "candidate_specs",
           "models_markdown", "spec"]


#: every term kind by name, from the kind modules' constants (the one table; no import registers
#: anything). Adding a kind: its module's constant here and its models in :data:`MODELS`.
KINDS: dict[str, TermKind] = {k.name: k for k in (
    diffuse.LAMBERT, diffuse.WRAP, depthmap.TRANSMISSION, viewlut.VLUT,
    preintegrated.PREINTEGRATED, transmittance.TRANSMITTANCE, hdrp.HDRP_TRANSMISSION,
    localthickness.LOCALTHICKNESS, filament.FILAMENT, twosided.TWOSIDED, tsd.TSD,
    tsd_tsm.TSD_TSM, ssss.SSSS, learned.LEARNED, marched.MARCHED, painted.PAINTED, fog.FOG,
)}


def kind(name: str) -> TermKind:
    """The kind ``name``; ``ValueError`` for an unknown one (never a silent default)."""
    if name not in KINDS:
        raise InputError(f"term kind: unknown kind {name!r}; known: {', '.join(sorted(KINDS))}.")
    return KINDS[name]


def kinds() -> dict[str, TermKind]:
    """Every term kind by name (a copy of :data:`KINDS`)."""
    return dict(KINDS)


@dataclass(frozen=True)
class Use:
    """One term of a model.

    Attributes:
        kind: the registered term kind.
        name: its params key (default: the kind's name).
        rename: term option -> model option name (e.g. ``{"bias": "trans_bias"}``).
        only: the term options the model exposes (None: all of the kind's), before renaming.
        when: (model option, value): the term is present only when that option has that value.
    """

    kind: str
    name: str | None = None
    rename: Mapping = field(default_factory=dict)
    only: tuple | None = None
    when: tuple | None = None

    @property
    def key(self) -> str:
        return self.name or self.kind

    def exposed(self) -> dict[str, str]:
        """{model option name: term option name} this use reads."""
        spec = kind(self.kind)
        names = [o.name for o in spec.options if self.only is None or o.name in self.only]
        return {self.rename.get(n, n): n for n in names}

    def active(self, opts: Mapping) -> bool:
        return self.when is None or opts.get(self.when[0]) == self.when[1]


@dataclass(frozen=True)
class Candidate:
    """One entry of ``auto``'s candidate list."""

    label: str
    model: str
    options: tuple = ()  # sorted (key, value) pairs
    quick: bool = True  # also in the shorter (--quick-selection) list


@dataclass(frozen=True)
class ModelSpec:
    """A named model.

    Attributes:
        name: ``--model NAME``.
        summary: one line (README table, CLI help).
        uses: its terms.
        choices: model-level options that pick terms (e.g. depthmap's ``front``).
        scene_kind: ``object`` or ``fog``: the scenes ``auto`` offers it for.
        cost: rank in ``auto``'s cheapest-first order (by construction: passes and parameters
            grow along it; measured milliseconds are reported beside, never used to order).
        candidates: its ``auto`` candidates: (label, options, in the quick list).
        parent: (the model's options, defaults filled in) -> (parent model name, its options):
            the simpler model this one contains (:mod:`difftrans.render.nesting`; the fitter warm
            starts from the parent's fit); None for a root (Lambert, the fog).
    """

    name: str
    summary: str
    uses: tuple
    choices: tuple = ()
    scene_kind: str = "object"
    cost: int = 0
    candidates: tuple = ()
    parent: Callable | None = None

    def options(self) -> dict[str, Option]:
        """{model option name: the Option spec it is validated with}."""
        out = {o.name: o for o in self.choices}
        for u in self.uses:
            spec = kind(u.kind)
            for model_name, term_name in u.exposed().items():
                o = spec.option(term_name)
                out.setdefault(model_name, Option(model_name, o.default, o.type, o.choices, o.lo,
                                                  o.hi, o.help, o.prior))
        return out

    def parse(self, given: Mapping) -> dict:
        """The given options validated (types, ranges, applicability); defaults not filled in.

        Raises:
            ValueError: unknown option, bad value, or an option of a term the choices exclude.
        """
        known = self.options()
        unknown = set(given) - set(known)
        if unknown:
            raise InputError(f"model {self.name}: unknown option(s) {', '.join(sorted(unknown))}; "
                             f"allowed: {', '.join(sorted(known))}.")
        out = {k: known[k].parse(v) for k, v in given.items()}
        chosen = {o.name: out.get(o.name, o.default) for o in self.choices}
        for k in out:
            if k in chosen:
                continue
            users = [u for u in self.uses if k in u.exposed()]
            if not any(u.active(chosen) for u in users):
                cond = " or ".join(f"{u.when[0]} = {u.when[1]!r}" for u in users if u.when)
                raise FieldError(k, f"applies only when {cond}.")
        return out

    def build(self, prior: Prior | None, given: Mapping) -> Model:
        opts = self.parse(given)
        chosen = {o.name: opts.get(o.name, o.default) for o in self.choices}
        terms, recorded = [], dict(opts)
        for u in self.uses:
            if not u.active(chosen):
                continue
            spec = kind(u.kind)
            term_opts = {t: opts[m] for m, t in u.exposed().items() if m in opts}
            term = spec.make(prior, name=u.key, **term_opts)
            terms.append(term)
            # scene-scaled defaults are recorded, so the model rebuilds without the prior
            for m, t in u.exposed().items():
                if spec.option(t).prior is not None and prior is not None:
                    recorded.setdefault(m, term.settings[t])
        return Model(name=self.name, terms=tuple(terms), options=recorded)


def _c(label: str, model: str, quick: bool = True, **opts) -> Candidate:
    return Candidate(label, model, tuple(sorted(opts.items())), quick)


_FRONT = Option("front", "wrap", "str", choices=("lambert", "wrap"),
                help="the front-lit diffuse term")
#: the references add their back-light term to Lambert (SeparableSSS Main.fx; the Frostbite talk)
_FRONT_LAMBERT = Option("front", "lambert", "str", choices=("lambert", "wrap"),
                        help="the front-lit diffuse term")
_FORM = Option("form", "jimenez", "str", choices=("jimenez", "hdrp"),
               help="jimenez: sum-of-Gaussians profile (2010) | hdrp: HDRP's Burley transmission")


def _keep(*keys, **renamed):
    """A parent rule passing the child's options ``keys`` on unchanged, and ``renamed``
    (parent option = child option) under another name."""
    def pick(o: Mapping) -> dict:
        return {k: o[k] for k in keys} | {k: o[v] for k, v in renamed.items()}
    return pick


def _to(name: str, *keys, **renamed):
    """The parent ``name`` with the child's options ``keys`` (and ``renamed``) passed on."""
    pick = _keep(*keys, **renamed)
    return lambda o: (name, pick(o))


def _front_parent(o: Mapping):
    """The front-lit term's own model: Lambert, or wrap with the child's wrap variant."""
    if o["front"] == "lambert":
        return "lambert", {"shadows": o["shadows"]}
    return "wrap", {"variant": o["wrap_variant"], "shadows": o["shadows"]}


def _painted_parent(o: Mapping):
    """The depth-map trick with the painted term's profile and front (its maps ≡ 1)."""
    keep = {k: o[k] for k in ("front", "shadows", "profile", "ramp_size", "t_max", "monotone",
                              "fresnel", "bias", "filtering")}
    return "depthmap", keep | ({"wrap_variant": o["wrap_variant"]} if o["front"] == "wrap" else {})


_TSD_OPTIONS = ("kernel", "n_gauss", "mix", "stretch", "edge", "shadows", "bias", "levels")


def _fronted(*uses) -> tuple:
    """The front-lit diffuse term (``front`` picks Lambert or wrap) and the given terms."""
    return (Use("lambert", only=("shadows",), when=("front", "lambert")),
            Use("wrap", only=("variant", "shadows"), rename={"variant": "wrap_variant"},
                when=("front", "wrap"))) + uses

MODELS: dict[str, ModelSpec] = {m.name: m for m in (
    ModelSpec("lambert", "Lambert, best-fit albedo: the opaque baseline", (Use("lambert"),), cost=0,
              candidates=(_c("lambert", "lambert"),)),
    ModelSpec("wrap", "wrap lighting, per-channel wrap (or a baked n·l ramp)", (Use("wrap"),), cost=1,
              candidates=(_c("wrap", "wrap"),), parent=_to("lambert", "shadows", "bias")),
    ModelSpec("depthmap", "front diffuse + depth-map transmission T(t)",
              (Use("lambert", only=("shadows",), when=("front", "lambert")),
               Use("wrap", only=("variant", "shadows"), rename={"variant": "wrap_variant"},
                   when=("front", "wrap")),
               Use("transmission")),
              choices=(_FRONT,), cost=2,
              candidates=tuple(_c(f"depthmap ramp {k}", "depthmap", k in (2, 8), ramp_size=k)
                               for k in (2, 4, 8, 16, 32)), parent=_front_parent),
    ModelSpec("fog", "volume fog over the backdrop from view-ray thickness", (Use("fog"),),
              scene_kind="fog", cost=0,
              candidates=(_c("fog physical", "fog", form="physical"),
                          _c("fog ramp_add 8", "fog", form="ramp_add", ramp_size=8),
                          _c("fog ramp 4", "fog", form="ramp", ramp_size=4),
                          _c("fog ramp 16", "fog", False, form="ramp", ramp_size=16))),
    ModelSpec("tsd", "texture-space diffusion (light map blurred in UV space)", (Use("tsd"),), cost=3,
              candidates=(_c("tsd gauss", "tsd", kernel="gauss"),)
              + tuple(_c(f"tsd {n} gaussians", "tsd", n < 3, kernel="gaussians", n_gauss=n)
                      for n in (1, 2, 3)), parent=_to("lambert", "shadows", "bias")),
    ModelSpec("combined", "texture-space diffusion + depth-map transmission",
              (Use("tsd"), Use("transmission", rename={"bias": "trans_bias"})), cost=4,
              candidates=(_c("combined", "combined"),), parent=_to("tsd", *_TSD_OPTIONS)),
    ModelSpec("preintegrated", "pre-integrated skin LUT over (n·l, curvature)",
              (Use("preintegrated"),), cost=2, parent=_to("lambert", "shadows", "bias")),
    # one texture fetch per light (two with thickness slices): as cheap as the depth-map ramp
    ModelSpec("lut", "fitted view-dependent LUT over (n·l, v·l[, thickness]), regularised",
              (Use("vlut"),), cost=2,
              candidates=(_c("lut 16x8", "lut"), _c("lut poly2", "lut", vl_form="poly"),
                          _c("lut 16x8x4 thickness", "lut", False, slices=4)),
              parent=_to("wrap", "shadows", "bias")),
    # one depth-map fetch per light (HDRP thin: a baked texture instead), like the depth-map ramp
    ModelSpec("transmittance", "front diffuse + transmittance: Jimenez 2010 sum of Gaussians "
              "(shadow-map thickness) or HDRP's Burley form (thick / thin)",
              _fronted(Use("transmittance", when=("form", "jimenez")),
                       Use("hdrp_transmission", when=("form", "hdrp"))),
              choices=(_FRONT_LAMBERT, _FORM), cost=2,
              candidates=(_c("transmittance skin", "transmittance"),
                          _c("transmittance fitted", "transmittance", False, profile="fitted"),
                          _c("transmittance hdrp thick", "transmittance", False, form="hdrp"),
                          _c("transmittance hdrp thin", "transmittance", False, form="hdrp",
                             mode="thin")), parent=_front_parent),
    # a baked texture fetch and a pow per light, no light-space map
    ModelSpec("localthickness", "front diffuse + Frostbite local-thickness translucency",
              _fronted(Use("localthickness")), choices=(_FRONT_LAMBERT,), cost=2,
              candidates=(_c("localthickness", "localthickness"),), parent=_front_parent),
    # two screen passes of N taps per frame, no atlas: cheaper than texture-space diffusion
    ModelSpec("ssss", "separable screen-space SSS (two 1D blurs of the lit diffuse image)",
              (Use("ssss"),), cost=2,
              candidates=(_c("ssss gaussians", "ssss"),
                          _c("ssss burley", "ssss", False, profile="burley")),
              parent=_to("lambert", "shadows", "bias")),
    # one light evaluation with a lobe or two, no map (the map thickness: one depth fetch): as wrap
    ModelSpec("filament", "Filament's subsurface model (subsurfaceColor, subsurfacePower, thickness)",
              (Use("filament"),), cost=1, candidates=(_c("filament", "filament"),),
              parent=_to("lambert", "shadows", "bias")),
    ModelSpec("twosided", "two-sided wrap (Unreal Substrate TwoSidedWrap): wrap + transmitted back side",
              (Use("twosided"),), cost=1, candidates=(_c("twosided", "twosided"),),
              # its front lobe is the energy-normalised wrap: nested from that variant, exactly
              parent=lambda o: ("wrap", {"variant": "energy", "shadows": o["shadows"], "bias": o["bias"]})),
    # texture-space diffusion plus a depth/uv map lookup and one blurred map per component
    ModelSpec("tsd_tsm", "texture-space diffusion with translucent shadow maps (light carried "
              "through the depth map)", (Use("tsd_tsm"),), cost=5,
              candidates=(_c("tsd_tsm", "tsd_tsm"),
                          _c("tsd_tsm 3 gaussians", "tsd_tsm", False, kernel="gaussians", n_gauss=3)),
              parent=_to("tsd", *_TSD_OPTIONS)),
    # the atlas passes of texture-space diffusion at K widths, then a small network per pixel and
    # light: the costliest screen pass here; fitted, not chosen by ``auto``
    ModelSpec("learned", "learned: a tiny per-pixel MLP over the passes weighting the sharp, "
              "texture-space blurred and transmitted light per channel", (Use("learned_mlp"),),
              cost=6, parent=_to("lambert", "shadows", "bias")),
    # N depth-map fetches (and entry normals) per light and pixel: a marched depthmap; fitted,
    # not chosen by ``auto``
    ModelSpec("marched", "front diffuse + single scattering marched along the refracted view ray "
              "(N depth-map samples, Henyey-Greenstein phase)", _fronted(Use("marched_ss")),
              choices=(_FRONT_LAMBERT,), cost=3, parent=_front_parent),
    # the depth-map fetch plus a few small atlas-map fetches per light and pixel; fitted, not
    # chosen by ``auto``; maps ≡ 1 is the depth-map trick, its parent
    ModelSpec("painted", "front diffuse + depth-map transmission modulated by fitted atlas maps "
              "(density scaling the thickness, tint; one pair per layer)",
              _fronted(Use("painted_maps")), choices=(_FRONT,), cost=3, parent=_painted_parent),
)}

MODEL_NAMES = tuple(MODELS)


def spec(name: str) -> ModelSpec:
    """The registered model ``name``; ValueError naming the choices otherwise."""
    if name not in MODELS:
        raise FieldError("model", f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)} "
                         "(or 'auto' for model selection in `difftrans fit`).")
    return MODELS[name]


def model_options(name: str) -> set[str]:
    """The option names ``make_model(name, ...)`` accepts."""
    return set(spec(name).options())


def parse_model_options(name: str, options: Mapping) -> dict:
    """Validate options for a model before any work (types, ranges, applicability)."""
    return spec(name).parse(options)


def option_strings(items) -> dict:
    """``key=value`` strings -> {key: value}, each value parsed as JSON when it parses (8, 2.5,
    true, [1, 2]) and kept as the string otherwise — what :meth:`Option.parse` expects; validate
    the result with :func:`parse_model_options`.

    Raises:
        ValueError: an item without ``=``.
    """
    import json

    out = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(f"expected key=value, got {item!r}.")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = json.loads(v)
        except json.JSONDecodeError:
            out[k.strip()] = v
    return out


def make_model(name: str, prior: Prior | None = None, **options) -> Model:
    """A named model with options.

    Raises:
        ValueError: unknown model, unknown option or a bad option value.
    """
    return spec(name).build(prior, options)


def candidate_specs(scene_kind: str = "object", quick: bool = False) -> list[Candidate]:
    """``auto``'s candidates for a kind of scene, cheapest first (by each model's cost rank, then
    declaration order)."""
    pool = sorted((m for m in MODELS.values() if m.scene_kind == scene_kind and m.candidates),
                  key=lambda m: m.cost)
    return [c for m in pool for c in m.candidates if c.quick or not quick]


def models_markdown() -> str:
    """The README's model table (name, terms and their sources, options)."""
    rows = ["| model | what | terms (source) | options |", "|---|---|---|---|"]
    for m in MODELS.values():
        terms = "; ".join(f"{u.key}: {kind(u.kind).source}" for u in m.uses
                          if u.when is None or u.when[1] == next((o.default for o in m.choices
                                                                  if o.name == u.when[0]), None))
        opts = ", ".join(f"`{o.describe()}`" for o in m.options().values())
        rows.append(f"| `{m.name}` | {m.summary} | {terms} | {opts} |")
    return "\n".join(rows) + "\n"


def parent_model(model: Model, prior: Prior | None = None) -> Model | None:
    """The registry's parent of ``model`` (built with options derived from the model's), or None
    for a root (Lambert, the fog) or a model the registry does not name."""
    spec = MODELS.get(model.name)
    if spec is None or spec.parent is None:
        return None
    opts = {k: model.options.get(k, o.default) for k, o in spec.options().items()}
    name, popts = spec.parent(opts)
    return make_model(name, prior, **popts)


@dataclass(frozen=True)
class SceneKind:
    """What a kind of scene (:attr:`~difftrans.scene.Scene.kind`) needs of the models: the
    baseline its look is measured against.

    Attributes:
        name: ``object`` or ``fog``.
        baseline: the baseline's model (of :data:`MODELS`).
        label: the baseline's name in reports and tables.
        baseline_options: the baseline model's options.
        clear: None: the baseline is fitted like any family (Lambert on an object); else
            ``(model, prior) -> params`` at which the baseline model adds nothing (a fog at zero
            density: the backdrop itself), rendered, never fitted.
    """

    name: str
    baseline: str
    label: str
    baseline_options: Mapping = field(default_factory=dict)
    clear: Callable | None = None

    @property
    def fitted(self) -> bool:
        """Whether the baseline is a fit (else the scene's own backdrop, rendered)."""
        return self.clear is None


#: the kinds of scene: an object (Lambert's look is 0) and a fog volume (no fog is 0)
SCENE_KINDS: dict[str, SceneKind] = {k.name: k for k in (
    SceneKind("object", "lambert", "lambert"),
    SceneKind("fog", "fog", "no fog (backdrop)", {"form": "physical"},
              clear=lambda model, prior: {t.name: fog.clear(t, prior) for t in model.terms}),
)}


def scene_kind(name: str) -> SceneKind:
    """The scene kind ``name``; ``FieldError`` for an unknown one."""
    if name not in SCENE_KINDS:
        raise FieldError("kind", f"unknown scene kind {name!r}; use one of {', '.join(SCENE_KINDS)}.")
    return SCENE_KINDS[name]


def baseline_model(kind: str, prior: Prior | None = None) -> Model:
    """The baseline model of the scene kind ``kind`` (built with ``prior``)."""
    sk = scene_kind(kind)
    return make_model(sk.baseline, prior, **sk.baseline_options)
