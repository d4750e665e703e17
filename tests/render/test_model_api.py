"""The model API: declared passes, parameter counts, the registry's validation, random starts,
equality/hashing (models are static jit arguments) and the options round trip."""

from __future__ import annotations

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from difftrans.materials import preset  # noqa: E402
from difftrans.passes import PASSES  # noqa: E402
from difftrans.render.constraints import Constraint, count_params  # noqa: E402
from difftrans.render.model import Prior  # noqa: E402
from difftrans.render.registry import MODEL_NAMES, MODELS, make_model, model_options  # noqa: E402
from tests.render import model_fixtures as F  # noqa: E402


def test_registry_names():
    """Every model name is unique, has a spec under its own name and at least one test
    configuration (the configurations come from tests/configs.py, the names from the registry)."""
    assert len(set(MODEL_NAMES)) == len(MODEL_NAMES) and MODEL_NAMES
    assert all(MODELS[n].name == n for n in MODEL_NAMES)
    assert {F.CONFIGS[c][0] for c in F.CONFIGS} == set(MODEL_NAMES)


def _declared_size(model) -> int:
    """Scalars declared by the terms' ``Param`` shapes (read without calling ``init``)."""
    return sum(int(np.prod(f.shape, dtype=int)) for t in model.terms for f in t.fields().values())


@pytest.mark.parametrize("config", list(F.CONFIGS))
def test_declared_passes_and_parameter_count(config):
    m = F.make(config)
    # the model's passes are the screen and its terms' (which pass each term really reads: test_model_grads'
    # test_declared_passes_suffice), every one a pass the builder knows, the screen always
    assert m.passes == frozenset({"screen"}).union(*(t.passes for t in m.terms))
    assert "screen" in m.passes and m.passes <= PASSES
    init = m.init(F.PRIOR)
    n = _declared_size(m)
    assert n > 0
    # the count from the declared shapes, from init's arrays and from the model agree
    assert m.n_params(F.PRIOR) == count_params(init) == n
    assert m.n_params() == n  # the default prior
    assert sum(int(np.size(x)) for x in jax.tree.leaves(init)) == n
    # the constraints mirror the parameters leaf by leaf
    assert jax.tree.structure(m.constraints, is_leaf=lambda c: isinstance(c, Constraint)) == \
        jax.tree.structure(init)
    assert all(isinstance(c, Constraint) for c in
               jax.tree.leaves(m.constraints, is_leaf=lambda c: isinstance(c, Constraint)))
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(init))
    d = m.describe()
    assert d["name"] == F.CONFIGS[config][0] and d["passes"] == sorted(m.passes)


def test_mix_off_counts_no_parameter():
    on = make_model("tsd", F.PRIOR)
    off = make_model("tsd", F.PRIOR, mix=False)
    assert on.n_params(F.PRIOR) - off.n_params(F.PRIOR) == 3


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_builds_with_defaults(name):
    for m in (make_model(name), make_model(name, F.PRIOR)):
        assert m.name == name and m.passes >= {"screen"} and m.n_params(F.PRIOR) > 0
        assert m.over_backdrop == (name == "fog")


def test_unknown_model_is_an_error_naming_it():
    with pytest.raises(ValueError, match="'sss'") as e:
        make_model("sss", F.PRIOR)
    assert "lambert" in str(e.value)  # and it lists the choices


@pytest.mark.parametrize("name,bad", [("lambert", {"wrap": 0.5}), ("wrap", {"kernel": "gauss"}),
                                      ("depthmap", {"edge": "dilate", "colour": 1}),
                                      ("fog", {"profile": "exp"}), ("tsd", {"front": "wrap"}),
                                      ("combined", {"form": "ramp"}),
                                      ("preintegrated", {"variant": "energy"})])
def test_unknown_options_are_errors_naming_them(name, bad):
    with pytest.raises(ValueError) as e:
        make_model(name, F.PRIOR, **bad)
    for k in bad:
        assert k in str(e.value)
    assert name in str(e.value)


@pytest.mark.parametrize("name,opts,word", [
    ("wrap", {"variant": "smooth"}, "smooth"), ("wrap", {"variant": "baked", "ramp_size": 1}, "ramp_size"),
    ("depthmap", {"front": "phong"}, "phong"), ("depthmap", {"profile": "gauss"}, "gauss"),
    ("depthmap", {"thickness": "guess"}, "guess"), ("depthmap", {"filtering": "cubic"}, "cubic"),
    ("depthmap", {"ramp_size": 0}, "ramp_size"),
    ("fog", {"form": "exp"}, "exp"), ("fog", {"form": "ramp", "ramp_size": 0}, "ramp_size"),
    ("tsd", {"kernel": "box"}, "box"), ("tsd", {"edge": "wrap"}, "wrap"),
    ("tsd", {"kernel": "gaussians", "n_gauss": 0}, "n_gauss"), ("tsd", {"levels": 1}, "levels"),
    ("combined", {"edge": "mirror"}, "mirror"),
    ("preintegrated", {"lut": "table"}, "table"), ("preintegrated", {"kernel": "gauss"}, "gauss")])
def test_invalid_option_values_are_errors_at_construction(name, opts, word):
    with pytest.raises(ValueError, match=word):
        make_model(name, F.PRIOR, **opts)


def test_single_level_without_stretch_is_fine():
    m = make_model("tsd", F.PRIOR, levels=1, stretch=False)
    assert m.terms[0].options["levels"] == 1


@pytest.mark.parametrize("config", F.one_per_constraint())
def test_random_init_is_reproducible_and_valid(config):
    m = F.make(config)
    k = jax.random.key(42)
    a = m.random_init(k, F.PRIOR, 0.5)
    b = m.random_init(k, F.PRIOR, 0.5)
    c = m.random_init(jax.random.key(43), F.PRIOR, 0.5)
    assert jax.tree.structure(a) == jax.tree.structure(m.init(F.PRIOR))
    for x, y, z in zip(jax.tree.leaves(a), jax.tree.leaves(b), jax.tree.leaves(c), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert x.size == 0 or not np.array_equal(np.asarray(x), np.asarray(z))
        assert np.all(np.isfinite(np.asarray(x)))
    # scale 0 is the initial guess (up to the transforms' round trip)
    z = m.random_init(k, F.PRIOR, 0.0)
    for x, y in zip(jax.tree.leaves(z), jax.tree.leaves(m.init(F.PRIOR)), strict=True):
        # (flat ramp steps come back as steps of 1e-6: the inverse clamps steps to > 0)
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=2e-3, atol=2e-5)


def test_equal_models_hash_equal_and_differ_by_any_option():
    a, b = make_model("tsd", F.PRIOR, kernel="burley"), make_model("tsd", F.PRIOR, kernel="burley")
    assert a == b and hash(a) == hash(b)
    assert a != make_model("tsd", F.PRIOR, kernel="burley", edge="none")
    assert a != make_model("tsd", F.PRIOR)
    assert make_model("lambert") != make_model("wrap")


def test_models_built_from_different_priors_are_different_static_arguments():
    """The prior sets defaults (ramp span t_max, kappa_max) that change the traced function: two
    such models must not compare equal, or a jit cache keyed on the model reuses the wrong one."""
    small = Prior(preset("skin1"), radius=5.0, thickness_scale=10.0)
    scaled = []
    for name in MODEL_NAMES:
        a, b = make_model(name, F.PRIOR), make_model(name, small)
        # an option the prior scales and the model keeps (irrelevant ones are zeroed) must make
        # the models differ; without one they are the same static argument
        kept = any(ta.options != tb.options for ta, tb in zip(a.terms, b.terms, strict=True))
        assert (a != b) == kept, name
        scaled += [name] if kept else []
    assert scaled, "no model keeps an option the prior sets: the check above tested nothing"
    a, b = make_model("preintegrated", F.PRIOR), make_model("preintegrated", small)
    assert a.terms[0].options["kappa_max"] != b.terms[0].options["kappa_max"]
    f = jax.jit(lambda model, x: x * model.terms[0].options["kappa_max"], static_argnums=0)
    assert float(f(a, 1.0)) != float(f(b, 1.0))


@pytest.mark.parametrize("config", list(F.CONFIGS))
def test_options_round_trip_rebuilds_the_model(config):
    """make_model(name, **model.options) without the prior rebuilds the same model (what a saved
    fit needs), including the defaults the prior set."""
    m = F.make(config, Prior(preset("marble"), radius=7.0, thickness_scale=14.0))
    again = make_model(m.name, **m.options)
    assert again == m
    assert [t.options for t in again.terms] == [t.options for t in m.terms]
    assert set(m.options) <= model_options(m.name) | {"t_max"}
