"""`difftrans fit --model painted` end to end on the skin sphere at tiny settings, nested from its
fitted parent (the depth-map trick), then `difftrans export` of its GLSL, HLSL and textures (their
compilation and match with JAX in GL are checked per configuration in tests/export)."""

from __future__ import annotations

import json

import pytest


def _find(doc, key):
    """Every dict inside ``doc`` holding ``key``."""
    if isinstance(doc, dict):
        if key in doc:
            yield doc
        for v in doc.values():
            yield from _find(v, key)
    elif isinstance(doc, list):
        for v in doc:
            yield from _find(v, key)


@pytest.mark.slow
def test_fit_painted_and_export(tmp_path, capsys):
    from difftrans.cli import main

    out = tmp_path / "fit"
    main(["fit", "skin_sphere", "--model", "painted", "-o", "map_size=4", "-o", "layers=2",
          "--res", "16", "16", "--spp", "8", "--score-spp", "16", "--no-adaptive", "--steps", "5",
          "--folds", "2", "--shadow-res", "64", "--out", str(out)])
    assert "report:" in capsys.readouterr().out
    params = json.loads((out / "params.json").read_text())
    fields = {"painted_maps.ramp", "painted_maps.density", "painted_maps.tint",
              "painted_maps.interior_ramp", "painted_maps.interior_density",
              "painted_maps.interior_tint"}
    assert fields <= set(params["params"])
    assert all(min(map(min, params["params"][f"painted_maps.{m}"])) >= 0.0
               for m in ("density", "interior_density"))
    report = json.loads((out / "report.json").read_text())
    assert {r["light"] for r in report["per_light"]} == set(report["heldout_lights"])
    starts = list(_find(report, "registry_parent"))
    assert starts and all(st["registry_parent"] == "depthmap" and st["exact"] and st["parent"]
                          for st in starts)  # the registry parent, nested into the starts, exactly
    for fmt in ("glsl", "hlsl"):
        main(["export", str(out / "params.json"), "--format", fmt, "--out", str(tmp_path / fmt)])
        code = "".join(f.read_text() for f in (tmp_path / fmt).iterdir()
                       if f.suffix in (".glsl", ".hlsl"))
        assert "dt_term_painted_maps" in code and "dt_painted_maps_density_map" in code
    main(["export", str(out / "params.json"), "--format", "textures", "--out", str(tmp_path / "tex")])
    names = {f.name for f in (tmp_path / "tex").iterdir()}
    assert {"painted_maps_density.linear16.png", "painted_maps_tint.linear.exr",
            "painted_maps_interior_tint.linear.exr", "textures.json"} <= names
