"""Nesting (:mod:`difftrans.render.nesting`): every registered model with a parent renders its
parent's image at the nested parameters — to float precision where the nesting is exact, within
a documented tolerance where :func:`~difftrans.render.nesting.nesting_notes` say why not — the
nested parameters are values their constraints produce, every ``off`` hook switches its term off,
and every object model's chain of parents ends at Lambert.

The cases are read from the registries (``tests/configs.py`` and every model's defaults), never
from a list of names kept here. Inputs are the synthetic buffers of :mod:`.model_fixtures`
(random normals, so n·l spans [−1, 1] and every kink is crossed), except for the inexact
nestings of texture-space models: their image is the parent's only up to the atlas resampling,
which needs an atlas that parametrises the screen's surface (a tiny Mitsuba scene); a random
atlas has nothing to do with the screen.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from difftrans.render.diffuse import RampParams, WrapParams
from difftrans.render.model import Model, prior_from_scene
from difftrans.render.nesting import is_exact, nest_params, nesting_notes
from difftrans.render.registry import MODELS, kinds, make_model, parent_model
from tests.configs import CONFIGS
from tests.render import model_fixtures as F

#: exact nestings: the largest |child − parent| relative to the parent image's peak (float32)
EXACT_TOL = 1e-5
#: inexact ones: the RMS of child − parent over the image relative to its peak. The worst case
#: is texture-space diffusion without the mix and with a black gutter (edge none / normalize):
#: ~2 % on the 64² atlas (bilinear taps at chart edges read the gutter; ~4.5 % on a 32² one);
#: tables sampled between texels around the terminator stay below 2 %
INEXACT_RMS = 0.05
#: the largest |child − parent| / peak of an inexact nesting (a sample where a table's texel
#: interval straddles the terminator, ≤ 10 %, or at a chart edge of the atlas, ≤ 40 %)
INEXACT_MAX = 0.5
#: how far the random parent parameters are from the parent's initial guess (unconstrained)
SCALE = 0.5


def _cases() -> dict[str, tuple[str, dict]]:
    """{label: (model, options)}: every configuration of tests/configs.py and every registered
    model's defaults, each structure once."""
    seen, out = set(), {}
    items = [(k, c.model, c.options) for k, c in CONFIGS.items()]
    items += [(f"{name}-defaults", name, {}) for name in MODELS]
    for label, name, opts in items:
        model = make_model(name, F.PRIOR, **opts)
        if model.key in seen or parent_model(model, F.PRIOR) is None:
            continue
        seen.add(model.key)
        out[label] = (name, opts)
    return out


CASES = _cases()


@functools.cache
def _scene():
    from tests.scenes import tiny

    return tiny("skin_sphere", (16, 16), n_lights=2)


def _real(child: Model, parent: Model) -> bool:
    """Whether the case needs a real atlas (see the module docstring)."""
    return "uv" in child.passes and not is_exact(child, parent)


def _inputs(child: Model, parent: Model, real: bool):
    """(buffers, stacked lights) with every pass the two models read."""
    if not real:
        return F.random_case(seed=3, h=16, w=16, kind=("point", "directional"), n_lights=2)
    from difftrans.passes import PassOptions, build_inputs

    inputs = build_inputs(_scene(), child.passes | parent.passes,
                          PassOptions(shadow_resolution=64, uv_resolution=64))
    return inputs.buffers, inputs.lights


def _constraint_errors(model: Model, params: dict) -> list[str]:
    """Why a parameter set is not one the model's constraints produce (shape or value)."""
    errors = []
    assert set(params) == {t.name for t in model.terms}
    for t in model.terms:
        values = params[t.name]
        assert type(values) is type(t.params), f"{t.name}: {type(values).__name__}"
        for (field, spec), x in zip(t.fields().items(), values, strict=True):
            x = np.asarray(x)
            if x.shape != tuple(spec.shape):
                errors.append(f"{t.name}.{field}: shape {x.shape}, declared {spec.shape}")
            elif (why := spec.constraint.check(x)) is not None:
                errors.append(f"{t.name}.{field}: {why}")
    return errors


def _render(model: Model, params: dict, buffers, lights) -> np.ndarray:
    return np.asarray(jax.jit(model.render_lights)(params, buffers, lights), np.float64)


@pytest.mark.parametrize("label", sorted(CASES))
def test_nested_model_renders_its_parent(label):
    name, opts = CASES[label]
    child = make_model(name, F.PRIOR, **opts)
    parent = parent_model(child, F.PRIOR)
    real = _real(child, parent)
    prior = prior_from_scene(_scene()) if real else F.PRIOR
    if real:  # the scene's scale in the scene-scaled options of both
        child = make_model(name, prior, **opts)
        parent = parent_model(child, prior)
    buffers, lights = _inputs(child, parent, real)

    p_parent = parent.random_init(jax.random.key(7), prior, SCALE)
    p_child = nest_params(child, parent, p_parent, prior)
    assert not _constraint_errors(child, p_child)

    want = _render(parent, p_parent, buffers, lights)
    got = _render(child, p_child, buffers, lights)
    assert np.all(np.isfinite(got))
    peak = np.abs(want).max()
    assert peak > 0
    err = np.abs(got - want)
    notes = nesting_notes(child, parent)
    if not notes:
        assert err.max() <= EXACT_TOL * peak, f"exact nesting off by {err.max() / peak:.3g} of the peak"
        return
    assert all(isinstance(n, str) and n.split(": ", 1)[-1].strip() for n in notes)
    rms = float(np.sqrt(np.mean(err**2)))
    assert rms <= INEXACT_RMS * peak, f"RMS {rms / peak:.3g} of the peak ({notes})"
    assert err.max() <= INEXACT_MAX * peak, f"max {err.max() / peak:.3g} of the peak ({notes})"


def _compare(child: Model, parent: Model, p_parent: dict, buffers, lights) -> tuple[float, float]:
    """(max, RMS) of |child − parent| / the parent image's peak at the nested parameters."""
    p_child = nest_params(child, parent, p_parent, F.PRIOR)
    assert not _constraint_errors(child, p_child)
    want = _render(parent, p_parent, buffers, lights)
    err = np.abs(_render(child, p_child, buffers, lights) - want)
    peak = np.abs(want).max()
    return float(err.max() / peak), float(np.sqrt(np.mean(err**2)) / peak)


@pytest.mark.parametrize("child_name", ["twosided", "lut"])
@pytest.mark.parametrize("variant", ["energy", "baked"])
def test_wrap_children_take_every_wrap_variant(child_name, variant):
    """The registry's parents of two-sided wrap and the table are the plain wrap variant; their
    hooks also take the others. Two-sided wrap's front lobe is the energy-normalised wrap, so it
    takes that one exactly, and a baked ramp sampled from it up to the ramp's kink interval."""
    buffers, lights = F.random_case(seed=3, h=16, w=16, kind=("point", "directional"), n_lights=2)
    child = make_model(child_name, F.PRIOR)
    parent = make_model("wrap", F.PRIOR, variant=variant)
    p_parent = parent.random_init(jax.random.key(2), F.PRIOR, SCALE)
    if variant == "baked" and child_name == "twosided":
        x = np.linspace(-1.0, 1.0, parent.term("wrap").options["ramp_size"])[:, None]
        a, w = np.array([0.7, 0.5, 0.3]), np.array([0.2, 0.45, 0.7])
        p_parent = {"wrap": RampParams(jnp.asarray(a * np.maximum((x + w) / (1 + w) ** 2, 0.0),
                                                   jnp.float32))}
        p_child = nest_params(child, parent, p_parent, F.PRIOR)["twosided"]
        np.testing.assert_allclose(p_child.wrap, w, atol=1e-5)
        np.testing.assert_allclose(p_child.albedo, a, atol=1e-5)
    worst, rms = _compare(child, parent, p_parent, buffers, lights)
    if variant == "energy" and child_name == "twosided":
        assert worst <= EXACT_TOL
    else:
        assert rms <= INEXACT_RMS and worst <= INEXACT_MAX


def test_twosided_from_plain_wrap_is_exact_below_the_albedo_bound():
    """From max((n·l + w)/(1 + w), 0) the energy-normalised lobe needs the albedo a·(1 + w):
    exact while that is ≤ 1."""
    buffers, lights = F.random_case(seed=3, h=16, w=16, kind=("point", "directional"), n_lights=2)
    child, parent = make_model("twosided", F.PRIOR), make_model("wrap", F.PRIOR)
    p_parent = {"wrap": WrapParams(jnp.asarray([0.7, 0.5, 0.3]), jnp.asarray([0.4, 0.9, 0.1]))}
    worst, _ = _compare(child, parent, p_parent, buffers, lights)
    assert worst <= EXACT_TOL


def _off_terms() -> dict[str, tuple[str, dict, str]]:
    """{label: (model, options, term name)}: every term of the configurations whose kind can be
    switched off, each structure once."""
    seen, out = set(), {}
    for label, c in CONFIGS.items():
        for t in make_model(c.model, F.PRIOR, **c.options).terms:
            if t.spec.off is not None and t.key not in seen:
                seen.add(t.key)
                out[f"{label}-{t.name}"] = (c.model, c.options, t.name)
    return out


OFF = _off_terms()


def test_some_kinds_switch_off():
    assert {make_model(m, **o).term(n).kind for m, o, n in OFF.values()} == {
        name for name, k in kinds().items() if k.off is not None}


@pytest.mark.parametrize("label", sorted(OFF))
def test_off_renders_zero(label):
    name, opts, term_name = OFF[label]
    term = make_model(name, F.PRIOR, **opts).term(term_name)
    alone = Model("off", (term,))
    params = {term.name: term.spec.off(term, F.PRIOR)}
    assert not _constraint_errors(alone, params)
    buffers, lights = F.random_case(seed=5, h=12, w=12, kind=("point", "spot"), n_lights=2)
    img = _render(alone, params, buffers, lights)
    assert np.all(img == 0.0), f"max |image| {np.abs(img).max():.3g}"


def test_nestings_name_registered_kinds_and_say_why_when_inexact():
    every = kinds()
    for name, k in every.items():
        for parent_kind, how in k.nest.items():
            assert parent_kind in every, f"{name} nests unknown kind {parent_kind!r}"
            assert parent_kind != name
            assert callable(how.make)
            assert how.exact or how.note.strip(), f"{name} from {parent_kind}: no note"


def test_every_object_model_descends_from_lambert():
    for name, spec in MODELS.items():
        model = make_model(name)
        if spec.scene_kind != "object" or name == "lambert":
            assert spec.scene_kind != "object" or parent_model(model) is None
            continue
        chain = [name]
        while (model := parent_model(model)) is not None:
            assert model.name not in chain, f"a cycle: {chain + [model.name]}"
            assert MODELS[model.name].scene_kind == "object"
            chain.append(model.name)
        assert chain[-1] == "lambert", f"{name}: {' -> '.join(chain)}"
        assert len(chain) >= 2
