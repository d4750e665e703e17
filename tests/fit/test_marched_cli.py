"""`difftrans fit --model marched` end to end on the skin sphere at tiny settings, then `difftrans
export` of its GLSL and HLSL (their compilation and match with JAX in GL are checked per
configuration in tests/export)."""

from __future__ import annotations

import json

import pytest


@pytest.mark.slow
def test_fit_marched_and_export(tmp_path, capsys):
    from difftrans.cli import main

    out = tmp_path / "fit"
    main(["fit", "skin_sphere", "--model", "marched", "-o", "samples=4", "--res", "16", "16",
          "--spp", "8", "--score-spp", "16", "--no-adaptive", "--steps", "5", "--folds", "2",
          "--shadow-res", "64", "--no-nest", "--out", str(out)])
    assert "report:" in capsys.readouterr().out
    params = json.loads((out / "params.json").read_text())
    assert {"marched_ss.sigma_t", "marched_ss.albedo", "marched_ss.g"} <= set(params["params"])
    report = json.loads((out / "report.json").read_text())
    assert {r["light"] for r in report["per_light"]} == set(report["heldout_lights"])
    for fmt in ("glsl", "hlsl"):
        main(["export", str(out / "params.json"), "--format", fmt, "--out", str(tmp_path / fmt)])
        code = "".join(f.read_text() for f in (tmp_path / fmt).iterdir()
                       if f.suffix in (".glsl", ".hlsl"))
        assert "dt_term_marched_ss" in code and "DT_MARCHED_SS_SAMPLES" in code
