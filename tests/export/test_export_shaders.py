"""The generated shaders: GLSL compiles (glslangValidator, fragment stage, #version 330 + a main),
HLSL parses and compiles with glslang's HLSL front end, the code is ASCII, every fitted constant
is inlined exactly (float32 round trip), and the interface lists the textures it samples."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from difftrans.export import GLSL, HLSL, export_loaded, shader_source  # noqa: E402
from tests.export import export_fixtures as X  # noqa: E402

VALIDATOR = shutil.which("glslangValidator") or "/usr/bin/glslangValidator"
pytestmark = pytest.mark.skipif(not Path(VALIDATOR).exists(), reason="glslangValidator not installed")

GLSL_MAIN = """
uniform DtLight dt_light;
out vec4 frag;
void main() {
    DtSurface s;
    s.position = vec3(1.0, 2.0, 3.0);
    s.normal = vec3(0.0, 0.0, 1.0);
    s.view = vec3(0.0, 0.0, 1.0);
    s.uv = vec2(0.5, 0.5);
    s.curvature = 0.1;
    s.view_thickness = 2.0;
    s.local_thickness = 0.5;
    s.backdrop = vec3(0.1, 0.1, 0.1);
    frag = vec4(dt_shade(s, dt_light), 1.0);
}
"""

HLSL_MAIN = """
uniform DtLight dt_light;
float4 main(float4 pos : SV_Position) : SV_Target {
    DtSurface s;
    s.position = float3(1.0, 2.0, 3.0);
    s.normal = float3(0.0, 0.0, 1.0);
    s.view = float3(0.0, 0.0, 1.0);
    s.uv = float2(0.5, 0.5);
    s.curvature = 0.1;
    s.view_thickness = 2.0;
    s.local_thickness = 0.5;
    s.backdrop = float3(0.1, 0.1, 0.1);
    return float4(dt_shade(s, dt_light), 1.0);
}
"""

# the texture-space passes get their own entry points compiled too
GLSL_TSD_MAIN = """
uniform DtLight dt_light;
uniform int g_component;
layout(location = 0) out vec4 o0;
layout(location = 1) out vec4 o1;
void main() {
    vec3 n, d;
    dt_tsd_blur_h(g_component, ivec2(gl_FragCoord.xy), n, d);
    o0 = dt_tsd_texel(vec3(1.0), vec3(0.0, 0.0, 1.0), 1.0, dt_light) + vec4(n, 0.0);
    o1 = vec4(dt_tsd_blur_v(ivec2(gl_FragCoord.xy)) + d, 1.0);
}
"""

HLSL_TSD_MAIN = """
uniform DtLight dt_light;
uniform int g_component;
float4 main(float4 pos : SV_Position) : SV_Target {
    float3 n, d;
    dt_tsd_blur_h(g_component, int2(pos.xy), n, d);
    float4 t = dt_tsd_texel(float3(1.0, 1.0, 1.0), float3(0.0, 0.0, 1.0), 1.0, dt_light);
    return t + float4(n + d + dt_tsd_blur_v(int2(pos.xy)), 0.0);
}
"""


def _validate(tmp_path, name: str, code: str, hlsl: bool) -> subprocess.CompletedProcess:
    path = tmp_path / (name + (".hlsl" if hlsl else ".frag"))
    path.write_text(code)
    if hlsl:
        cmd = [VALIDATOR, "-V", "-D", "-e", "main", "-S", "frag", "-o", str(tmp_path / (name + ".spv")), str(path)]
    else:
        cmd = [VALIDATOR, "-S", "frag", str(path)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60)


CASES = [(label, "point") for label in X.CONFIGS] + [(label, "directional") for label in X.LIGHT_KIND_CONFIGS]


@pytest.mark.parametrize("label,kind", CASES)
def test_glsl_compiles_and_hlsl_parses(label, kind, tmp_path):
    lp = X.loaded(label, X.scene_for(label, kind))
    assert lp.specular == (kind == "directional")  # marble_dielectric has a rough dielectric boundary
    for dialect, main, tsd_main in ((GLSL, GLSL_MAIN, GLSL_TSD_MAIN), (HLSL, HLSL_MAIN, HLSL_TSD_MAIN)):
        src = shader_source(lp, dialect)
        src.code.encode("ascii")
        assert not re.search(r"^\s*#version", src.code, re.M)  # an include file: the caller's #version first
        assert "dt_shade" in src.code
        mains = [main] + ([tsd_main] if "dt_tsd_blur_h" in src.code else [])
        for i, m in enumerate(mains):
            head = "#version 330 core\n" if dialect is GLSL else ""
            r = _validate(tmp_path, f"{label}_{kind}_{i}", head + src.code + m, dialect is HLSL)
            assert r.returncode == 0, f"{dialect.name} {label}:\n{r.stdout}\n{r.stderr}"


def test_validator_rejects_broken_code(tmp_path):
    """The compile test can fail: a typo in the generated code is caught, in both front ends."""
    lp = X.loaded("wrap")
    for dialect, main in ((GLSL, GLSL_MAIN), (HLSL, HLSL_MAIN)):
        code = shader_source(lp, dialect).code.replace("dt_incident(L, s.position)", "dt_incident(L)")
        head = "#version 330 core\n" if dialect is GLSL else ""
        assert _validate(tmp_path, f"broken_{dialect.name}", head + code + main, dialect is HLSL).returncode != 0


_CONST = re.compile(r"const (?:vec3|float3) (DT_[A-Z0-9_]+) = (?:vec3|float3)\(([^)]*)\);")


def _inlines_colours(term) -> bool:
    """The term has an RGB parameter that is not a table (the shader inlines it as a constant)."""
    return any(tuple(f.shape) == (3,) and not f.axes for f in term.fields().values())


@pytest.mark.parametrize("label", X.labels_where(_inlines_colours))
def test_inlined_constants_are_the_fitted_values(label):
    lp = X.loaded(label)
    for dialect in (GLSL, HLSL):
        code = shader_source(lp, dialect).code
        found = {m.group(1): [float(x) for x in m.group(2).split(",")] for m in _CONST.finditer(code)}
        checked = 0
        for t in lp.model.terms:
            p = lp.params[t.name]
            for f in p._fields:
                v = np.asarray(getattr(p, f), np.float32)
                name = f"DT_{t.name.upper()}_{f.upper()}"
                if v.shape == (3,) and name in found:
                    np.testing.assert_array_equal(np.float32(found[name]), v, err_msg=name)
                    checked += 1
        assert checked >= 1


def test_tsd_kernel_constants(tmp_path):
    """The blur components in the shader are the fitted widths: gauss -> σ_rgb, gaussians -> √v."""
    lp = X.loaded("tsd_gaussians_norm")
    code = shader_source(lp, GLSL).code
    m = re.search(r"const vec3 DT_TSD_SIGMA_MM\[3\] = vec3\[3\]\((.*)\);", code)
    vals = np.array([float(x) for x in re.findall(r"[-0-9.e+]+(?=[,)])", m.group(1))]).reshape(3, 3)
    np.testing.assert_allclose(vals[:, 0], np.sqrt(np.asarray(lp.params["tsd"].variances)), rtol=1e-6)
    w = re.search(r"const vec3 DT_TSD_WEIGHT\[3\] = vec3\[3\]\((.*)\);", code)
    wv = np.array([float(x) for x in re.findall(r"[-0-9.e+]+(?=[,)])", w.group(1))]).reshape(3, 3)
    np.testing.assert_allclose(wv, np.asarray(lp.params["tsd"].weights), rtol=1e-6)


def test_interface_lists_the_tables(tmp_path):
    import json

    lp = X.loaded("combined")
    export_loaded(lp, "glsl", tmp_path)
    export_loaded(lp, "textures", tmp_path)
    iface = json.loads((tmp_path / "glsl.json").read_text())
    man = json.loads((tmp_path / "textures.json").read_text())
    assert iface["file"] == "difftrans_combined.glsl"
    assert {"dt_shade", "dt_tsd_texel", "dt_tsd_blur_h", "dt_tsd_blur_v"} <= set(iface["entry_points"])
    for e in man["textures"]:
        assert e["sampler"] in iface["textures"]
        assert (tmp_path / e["png"]).exists() and (tmp_path / e["exr"]).exists()
    assert {"dt_depth_map", "dt_shadow_map", "dt_tsd_light_map"} <= set(iface["textures"])
    assert "dt_depth_view_proj" in iface["uniforms"]
