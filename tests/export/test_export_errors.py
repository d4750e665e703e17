"""Bad input is refused with an error naming the field, and nothing is written: another format
or version, a missing field, a wrong shape, an unknown model/option/format, inconsistent terms,
non-finite or out-of-range values; a failure while writing leaves no partial output."""

from __future__ import annotations

import copy
import json
import os

import numpy as np
import pytest

from difftrans.export import PARAMS_FORMAT, PARAMS_VERSION, export, load_params  # noqa: E402
from tests.export import export_fixtures as X  # noqa: E402


@pytest.fixture(scope="module")
def good_doc():
    return X.document("depthmap_ramp")


def _bad(doc, mutate):
    d = copy.deepcopy(doc)
    mutate(d)
    return d


def _set(d, key, value):
    d[key] = value


BAD = {
    "format": (lambda d: _set(d, "format", "difftrans-report"), r"^format: .*difftrans-params"),
    "version": (lambda d: _set(d, "version", 2), r"^version: .*version 1.*got 2"),
    "missing_model": (lambda d: d.pop("model"), r"^model: missing field"),
    "missing_terms": (lambda d: d.pop("terms"), r"^terms: missing field"),
    "missing_eta": (lambda d: d.pop("eta"), r"^eta: missing field"),
    "missing_param": (lambda d: d["params"].pop("wrap.wrap"), r"params\['wrap.wrap'\]: missing"),
    "shape": (lambda d: _set(d["params"], "transmission.ramp", [[0.1, 0.1, 0.1]] * 3),
              r"params\['transmission.ramp'\]: expected shape \[8, 3\], got \[3, 3\]"),
    "unknown_model": (lambda d: _set(d, "model", "subsurface_magic"), r"^model: unknown model 'subsurface_magic'"),
    "unknown_option": (lambda d: d["options"].update(colour="red"), r"^options: .*unknown option.*colour"),
    "term_mismatch": (lambda d: d["terms"]["transmission"].update(profile="exp"),
                      r"^terms.transmission.profile: .*does not match"),
    "extra_param": (lambda d: _set(d["params"], "wrap.gamma", [1.0]), r"params\['wrap.gamma'\]: not a field"),
    "nan": (lambda d: _set(d["params"], "wrap.albedo", [0.5, float("nan"), 0.5]), r"params\['wrap.albedo'\]: non-finite"),
    "range": (lambda d: _set(d["params"], "wrap.albedo", [0.5, 1.5, 0.5]), r"params\['wrap.albedo'\]: values must be <= 1"),
    "units": (lambda d: d["units"].update(length="cm"), r"^units.length: .*mm"),
    "boundary": (lambda d: d["boundary"].update(type="mirror"), r"^boundary.type: "),
    "not_numbers": (lambda d: _set(d["params"], "wrap.wrap", ["a", "b", "c"]), r"params\['wrap.wrap'\]: expected .*numbers"),
    # finite in float64, inf in the float32 every shader and texture stores
    "float32_overflow": (lambda d: d["params"]["transmission.ramp"].__setitem__(0, [1e39] * 3),
                         r"params\['transmission.ramp'\]: value 1e\+39 overflows float32"),
    "boolean": (lambda d: _set(d["params"], "wrap.albedo", [True, False, True]),
                r"params\['wrap.albedo'\]: expected numbers, got true/false"),
    # the monotone ramp's constraint is a real check: a rising ramp is not one it produces
    "not_monotone": (lambda d: _set(d["params"], "transmission.ramp", [[0.1 * (k + 1)] * 3 for k in range(8)]),
                     r"params\['transmission.ramp'\]: values must fall along axis 0.*entry \d+ rises by 0.1 "),
    "eta_range": (lambda d: _set(d, "eta", 1e6), r"^eta: .*in \[1, 3\]"),
    "roughness_type": (lambda d: d["boundary"].update(roughness=[1]), r"^boundary.roughness: "),
    "roughness_range": (lambda d: d["boundary"].update(roughness=2.0), r"^boundary.roughness: .*\(0, 1\]"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_params_are_refused_and_nothing_is_written(case, good_doc, tmp_path):
    mutate, pattern = BAD[case]
    path = X.write_document(_bad(good_doc, mutate), tmp_path)
    with pytest.raises(ValueError, match=pattern):
        load_params(path)
    for fmt in ("glsl", "hlsl", "textures", "json"):
        out = tmp_path / f"out_{fmt}"
        with pytest.raises(ValueError, match=pattern):
            export(path, fmt, str(out))
        assert not out.exists()
    assert sorted(os.listdir(tmp_path)) == ["params.json"]  # no temporary folders left behind


def test_the_good_document_loads(good_doc, tmp_path):
    """The error cases above start from a valid document (so each failure is the mutation's)."""
    lp = load_params(X.write_document(good_doc, tmp_path))
    assert lp.doc["format"] == PARAMS_FORMAT and lp.doc["version"] == PARAMS_VERSION
    from difftrans.fit.fitting import flatten_params

    assert good_doc["params"] == flatten_params(lp.params)  # the fit's "term.field" layout
    model, params = lp.pair
    assert model is lp.model and params is lp.params


def test_not_json_and_missing_file(tmp_path):
    p = tmp_path / "params.json"
    p.write_text("{not json")
    with pytest.raises(ValueError, match="not readable JSON"):
        load_params(str(p))
    with pytest.raises(ValueError, match="no such file"):
        load_params(str(tmp_path / "nope.json"))


def test_unknown_format_writes_nothing(good_doc, tmp_path):
    path = X.write_document(good_doc, tmp_path)
    out = tmp_path / "out"
    with pytest.raises(ValueError, match=r"^format: use one of glsl, hlsl, textures, json, gltf, got 'fbx'"):
        export(path, "fbx", str(out))
    assert not out.exists()


def test_failure_while_writing_leaves_out_dir_untouched(good_doc, tmp_path, monkeypatch):
    """A crash half-way through writing (here: the EXR writer) leaves neither new files in an
    existing out_dir nor temporary folders next to it."""
    from difftrans import imageio

    path = X.write_document(good_doc, tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    export(path, "glsl", str(out), overwrite=True)  # a folder holding a user's file: only with overwrite
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(imageio, "write_exr", boom)
    with pytest.raises(OSError, match="disk full"):
        export(path, "textures", str(out))
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(os.listdir(tmp_path)) == ["out", "params.json"]
    fresh = tmp_path / "fresh"
    with pytest.raises(OSError):
        export(path, "textures", str(fresh))
    assert not fresh.exists()


def test_cli_export(good_doc, tmp_path):
    from difftrans.cli import main

    path = X.write_document(good_doc, tmp_path)
    out = tmp_path / "cli_out"
    assert main(["export", path, "--format", "json", "--out", str(out)]) == 0
    doc = json.loads((out / "engine.json").read_text())
    assert doc["model"] == "depthmap"
    sub = tmp_path / "sub"
    sub.mkdir()
    bad = X.write_document(_bad(good_doc, lambda d: _set(d, "version", 7)), sub)
    with pytest.raises(SystemExit) as exc:
        main(["export", bad, "--format", "glsl", "--out", str(tmp_path / "cli_bad")])
    assert exc.value.code == 2
    assert not (tmp_path / "cli_bad").exists()


def test_shape_errors_name_each_field(good_doc):
    """Every field of every term is checked (not only the first)."""
    from difftrans.export import parse_params

    lp = parse_params(good_doc)
    for t in lp.model.terms:
        for f in lp.params[t.name]._fields:
            key = f"{t.name}.{f}"
            d = copy.deepcopy(good_doc)
            d["params"][key] = np.zeros(np.shape(d["params"][key]) + (2,)).tolist()
            with pytest.raises(ValueError, match=rf"params\['{key}'\]: expected shape"):
                parse_params(d)


def test_export_guards_the_users_files(good_doc, tmp_path, capsys):
    """``export`` keeps the output record every command keeps (issue 30: ``--format json`` replaced
    a user's ``engine.json``): a user's file of a name the format writes, or a folder of the
    user's files, is refused with exit 2 naming --out and left unchanged; ``--overwrite`` replaces
    it; a rerun replaces its own files and the other formats' files stay."""
    from difftrans.cli import main

    (tmp_path / "fit").mkdir()
    path = X.write_document(good_doc, tmp_path / "fit")
    mine = tmp_path / "d"
    mine.mkdir()
    (mine / "engine.json").write_text("my settings")
    with pytest.raises(SystemExit) as exc:
        main(["export", path, "--format", "json", "--out", str(mine)])
    assert exc.value.code == 2
    assert capsys.readouterr().err.lstrip().startswith("error: --out: ")
    assert (mine / "engine.json").read_text() == "my settings"
    assert sorted(os.listdir(mine)) == ["engine.json"]  # no record, no staging folder left
    assert main(["export", path, "--format", "json", "--out", str(mine), "--overwrite"]) == 0
    assert json.loads((mine / "engine.json").read_text())["model"] == "depthmap"

    ours = tmp_path / "ours"
    assert main(["export", path, "--format", "glsl", "--out", str(ours)]) == 0
    glsl = sorted(os.listdir(ours))
    assert main(["export", path, "--format", "json", "--out", str(ours)]) == 0
    assert main(["export", path, "--format", "glsl", "--out", str(ours)]) == 0  # its own files: replaced
    assert set(glsl) | {"engine.json"} == set(os.listdir(ours))
    (ours / "glsl.json").write_text("edited by hand")  # changed since: the user's from now on
    with pytest.raises(SystemExit) as exc:
        main(["export", path, "--format", "glsl", "--out", str(ours)])
    assert exc.value.code == 2 and (ours / "glsl.json").read_text() == "edited by hand"
    assert not [n for n in os.listdir(ours) if n.startswith(".tmp-")]
