"""The registries as data: every registered model and term kind is tested (the shared config
registry covers it), every kind has its hooks, model options are typed and refused at parse time,
and the README's model table is the registry's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from difftrans.render import registry
from difftrans.render.registry import (
    MODEL_NAMES,
    kind,
    kinds,
    make_model,
    models_markdown,
    parse_model_options,
)
from tests.configs import EXPORT, RENDER
from tests.render import model_fixtures as F


def _kinds_of(configs) -> set[str]:
    return {t.kind for m, o in configs.values() for t in make_model(m, **o).terms}


def test_every_model_and_kind_has_a_test_configuration():
    assert {m for m, _ in RENDER.values()} == set(MODEL_NAMES)
    assert {m for m, _ in EXPORT.values()} == set(MODEL_NAMES)
    assert _kinds_of(RENDER) == set(kinds())
    assert _kinds_of(EXPORT) == set(kinds())


@pytest.mark.parametrize("name", sorted(kinds()))
def test_every_kind_declares_its_hooks(name):
    k = kind(name)
    assert k.summary and k.source and k.options
    assert k.shader is not None and k.engine is not None
    t = k.make()
    assert t.kind == name and t.name == name and t.spec is k
    # shapes without calling init: the declared shapes are those of init's arrays, field by field
    init = t.init(F.PRIOR)
    assert tuple(init._fields) == tuple(t.fields())
    assert {f: tuple(p.shape) for f, p in t.fields().items()} == \
        {f: tuple(np.shape(getattr(init, f))) for f in init._fields}


def test_the_kind_table_holds_every_kind_the_render_package_declares():
    """KINDS is written by hand in the registry: a kind module whose constant is left out of it
    (or a second constant under a taken name) fails here, found by importing every module of
    ``difftrans.render``, not from a list."""
    import importlib
    import pkgutil

    import difftrans.render as R
    from difftrans.render.term import TermKind

    declared = {}
    for info in pkgutil.iter_modules(R.__path__):
        mod = importlib.import_module(f"difftrans.render.{info.name}")
        for v in vars(mod).values():
            if isinstance(v, TermKind):
                declared.setdefault(v.name, set()).add(id(v))
    assert all(len(ids) == 1 for ids in declared.values()), declared
    assert set(declared) == set(kinds())
    assert all(id(kinds()[n]) in ids for n, ids in declared.items())


def test_unknown_kind_and_model_are_errors():
    with pytest.raises(ValueError, match="term kind: unknown kind 'bogus'"):
        kind("bogus")
    with pytest.raises(ValueError, match="model: unknown model 'bogus'"):
        make_model("bogus")


@pytest.mark.parametrize("model,opts,match", [
    ("depthmap", {"ramp_size": "abc"}, r"ramp_size: expected a whole number"),
    ("depthmap", {"ramp_size": 2.5}, r"ramp_size: expected a whole number"),
    ("depthmap", {"ramp_size": -3}, r"ramp_size: must be in 1\.\.256"),
    ("wrap", {"ramp_size": 1_000_000_000}, r"ramp_size: must be in 2\.\.256"),
    ("lambert", {"shadows": "maybe"}, r"shadows: expected true or false"),
    ("tsd", {"kernel": "box"}, r"kernel: use one of gauss, gaussians, burley"),
    ("preintegrated", {"grid": [4]}, r"grid: expected two whole numbers"),
    ("depthmap", {"front": "lambert", "wrap_variant": "energy"}, r"wrap_variant: applies only when front = 'wrap'"),
    ("wrap", {"nope": 1}, r"model wrap: unknown option\(s\) nope"),
])
def test_option_values_are_refused_at_parse_time(model, opts, match):
    with pytest.raises(ValueError, match=match):
        parse_model_options(model, opts)


def test_whole_floats_are_accepted_as_ints_never_rounded():
    assert parse_model_options("depthmap", {"ramp_size": 8.0}) == {"ramp_size": 8}
    assert make_model("depthmap", ramp_size=8.0).terms[1].options["ramp_size"] == 8


def test_auto_candidates_come_from_the_registry_cheapest_first():
    labels = [c.label for c in registry.candidate_specs("object")]
    assert labels[:2] == ["lambert", "wrap"] and labels[-3:] == ["combined", "tsd_tsm",
                                                                 "tsd_tsm 3 gaussians"]
    ranks = [registry.spec(c.model).cost for c in registry.candidate_specs("object")]
    assert ranks == sorted(ranks)
    quick = [c.label for c in registry.candidate_specs("object", quick=True)]
    assert set(quick) < set(labels)
    assert [c.model for c in registry.candidate_specs("fog")] == ["fog"] * 4


def test_readme_model_table_is_generated_from_the_registry():
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    assert models_markdown() in readme, "regenerate the README's model table with `difftrans models`"


def test_model_identity_is_its_structure():
    a = make_model("depthmap", ramp_size=8)
    b = make_model("depthmap")  # the same terms, defaults not spelled out
    assert a == b and hash(a) == hash(b)
    assert make_model("depthmap", ramp_size=4) != a
    # a term rebuilt with changed options is another structure; rebuilt unchanged, the same
    t = a.terms[1]
    assert t.rebuild() == t and t.rebuild(bias=0.3) != t


def test_every_scene_kind_names_a_baseline_of_its_own_kind():
    """Each kind of scene the models are for has a baseline model of that kind; an unfitted
    (clear) baseline renders the backdrop unchanged: a fog at zero density, whatever the form."""
    import jax

    from difftrans.render.registry import MODELS, SCENE_KINDS, baseline_model, scene_kind

    assert {m.scene_kind for m in MODELS.values()} == set(SCENE_KINDS)
    buf, li = F.random_case(61, h=10, w=10, kind="point")
    for name, sk in SCENE_KINDS.items():
        assert scene_kind(name) is sk
        m = baseline_model(name, F.PRIOR)
        assert MODELS[m.name].scene_kind == name
        if sk.fitted:
            continue
        img = np.asarray(jax.jit(m.__call__)(sk.clear(m, F.PRIOR), buf, li))
        np.testing.assert_allclose(img, np.asarray(li.backdrop), rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="kind: unknown scene kind 'lake'"):
        scene_kind("lake")


@pytest.mark.parametrize("label", [k for k, (m, _) in RENDER.items() if m == "fog"])
def test_a_clear_fog_passes_the_backdrop_in_every_form(label):
    import jax

    from difftrans.render.fog import clear

    model = F.make(label)
    buf, li = F.random_case(62, h=10, w=10, kind="spot")
    params = {t.name: clear(t, F.PRIOR) for t in model.terms}
    img = np.asarray(jax.jit(model.__call__)(params, buf, li))
    np.testing.assert_allclose(img, np.asarray(li.backdrop), rtol=1e-6, atol=1e-7)
