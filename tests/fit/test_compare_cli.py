"""`difftrans fit --model A --model B` (issue 28): every named model is fitted on the same folds
and references and appears in one report's comparison; the refusals come before any work."""

from __future__ import annotations

import json

from tests.test_cli_hardening import refused, run, scene_file, tree

FAST = ["--res", "12", "12", "--spp", "4", "--score-spp", "8", "--no-adaptive", "--steps", "15",
        "--shadow-res", "64", "--uv-res", "32", "--folds", "3"]


def test_two_models_are_both_fitted_and_compared_in_one_report(tmp_path, capsys):
    scene = scene_file(str(tmp_path), lights=("key", "fill", "rim"))
    out = tmp_path / "o"
    code, stdout, err = run(["fit", scene, "--model", "wrap", "--model", "lambert", "--out", out, *FAST],
                            capsys)
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    sel = report["selection"]
    assert sel["compared"] == ["lambert", "wrap"]  # the registry's cheapest-first order
    assert [r["label"] for r in sel["frontier"]] == ["lambert", "wrap"]
    assert sel["chosen"] in ("lambert", "wrap") and report["model"] == sel["chosen"]
    assert "Comparison of `lambert`, `wrap`" in (out / "report.md").read_text()
    assert "  lambert" in stdout and "  wrap" in stdout and "look" in stdout


def test_bad_model_lists_are_refused_before_the_work(tmp_path, capsys, monkeypatch):
    import difftrans.fit
    import difftrans.truth

    def boom(*a, **k):
        raise ZeroDivisionError("the work started: the check should have come first")

    monkeypatch.setattr(difftrans.fit, "fit_scene", boom)
    monkeypatch.setattr(difftrans.truth, "render_truth", boom)
    scene = scene_file(str(tmp_path))
    before = tree(tmp_path)
    for models, fields in ((["auto", "wrap"], ("--model", "auto alone")),
                           (["wrap", "wrap"], ("--model", "twice")),
                           (["wrap", "nosuch"], ("--model", "nosuch")),
                           (["wrap", "fog"], ("--model", "fog"))):
        args = [a for m in models for a in ("--model", m)]
        refused(["fit", scene, "--out", tmp_path / "o", *args, *FAST], capsys, *fields)
    refused(["fit", scene, "--out", tmp_path / "o", "--model", "wrap", "--model", "lut",
             "-o", "size=8", *FAST], capsys, "--option", "one model")
    assert tree(tmp_path) == before


def test_the_api_takes_a_list_and_a_list_of_one_is_that_model():
    import pytest

    from difftrans.fit import FitConfig
    from difftrans.fit.report import fit_scene
    from tests.scenes import tiny

    sc = tiny("skin_sphere", (8, 8), n_lights=3)
    with pytest.raises(ValueError, match="^model: .*auto"):
        fit_scene(sc, ["auto", "wrap"], FitConfig())
    with pytest.raises(ValueError, match="^options: "):
        fit_scene(sc, ["wrap", "lambert"], FitConfig(), options={"x": 1})
    with pytest.raises(ValueError, match="^model: "):
        fit_scene(sc, [], FitConfig())


def test_demo_quick_compares_three_models_exports_glsl_and_says_what_next(tmp_path, capsys, monkeypatch):
    """The flow of ``difftrans demo --quick`` at test sizes (its real sizes are timed in the
    README): the comparison, the report, the GLSL beside it and the next command."""
    from difftrans import defaults

    monkeypatch.setitem(defaults.DEMO_QUICK, "res", 12)
    for k, v in {"spp": 4, "score_spp": 8, "shadow_resolution": 64, "uv_resolution": 32}.items():
        monkeypatch.setitem(defaults.DEMO_QUICK, k, v)
    out = tmp_path / "demo"
    code, stdout, err = run(["demo", "--quick", "--steps", "15", "--out", out], capsys)
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    assert report["selection"]["compared"] == list(defaults.DEMO_QUICK["models"])
    assert any(p.suffix == ".glsl" for p in out.iterdir())
    assert "next: difftrans export" in stdout and "GLSL:" in stdout
    assert run(["demo", "--quick", "--steps", "15", "--out", out], capsys)[0] == 0  # its own folder
