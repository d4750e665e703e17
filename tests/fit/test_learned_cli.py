"""`difftrans fit --model learned` end to end on a mesh-file scene with training directions, then
`difftrans export` of its GLSL and HLSL (their compilation and match with JAX in GL are checked
per configuration in tests/export)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

SCENE = Path(__file__).resolve().parents[2] / "benchmarks" / "scenes" / "blob_jade.toml"


@pytest.mark.slow
def test_fit_learned_on_a_mesh_file_with_training_directions_and_export(tmp_path, capsys):
    from difftrans.cli import main

    out = tmp_path / "fit"
    main(["fit", str(SCENE), "--model", "learned", "-o", "width=4", "-o", "n_blur=2", "--res", "16", "16",
          "--spp", "8", "--score-spp", "16", "--no-adaptive", "--steps", "10", "--folds", "2",
          "--shadow-res", "64", "--uv-res", "32", "--train-directions", "3",
          "--train-directions-spp", "4", "--no-nest", "--out", str(out)])
    assert "report:" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    params = json.loads((out / "params.json").read_text())
    assert "learned" in json.dumps(params)
    # the training directions trained in every fold but were never held out or scored
    extra = {"train_dir00", "train_dir01", "train_dir02"}
    assert extra <= set(report["train_lights"]) and not extra & set(report["heldout_lights"])
    assert all(extra <= set(f["train"]) and not extra & set(f["heldout"]) for f in report["folds"])
    assert {r["light"] for r in report["per_light"]} == set(report["heldout_lights"])
    for fmt in ("glsl", "hlsl"):
        main(["export", str(out / "params.json"), "--format", fmt, "--out", str(tmp_path / fmt)])
        files = list((tmp_path / fmt).iterdir())
        code = "".join(f.read_text() for f in files if f.suffix in (".glsl", ".hlsl", ".frag", ".fx"))
        assert "dt_term_learned_mlp" in code and "DT_LEARNED_MLP_W_IN" in code, [f.name for f in files]
