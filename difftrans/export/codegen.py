"""Shader dialects: one source for the exported math, written once and printed as GLSL 330 core
or HLSL (Shader Model 5 syntax).

The generators in :mod:`difftrans.export.shaders` write their code with ``$`` placeholders that a
:class:`Dialect` fills in: ``$f2 $f3 $f4 $i2`` (vector types), ``$const`` (a compile-time constant
declaration), ``$mix(`` / ``$saturate(`` / ``$mul(`` / ``$v3(`` (lerp, clamp to [0, 1], matrix ×
column vector, a scalar broadcast to 3 components), ``$atan2(y, x)`` and ``$float(`` (int → float). Textures are
reached only through generated helpers ``dt_<name>_sample(uv)`` (bilinear, level 0),
``dt_<name>_fetch(ij)`` (one texel, integer coordinates) and ``dt_<name>_size()``, so texture
objects, samplers and their binding differ per dialect while the math is shared.

Conventions that differ between the dialects (and are handled here):

* matrices: ``$mul(M, v)`` is M·v with v a column vector; GLSL uploads column-major
  (``glUniformMatrix4fv(..., transpose = GL_TRUE, row_major_array)``), HLSL declares the matrix
  ``row_major`` so a row-major float[16] copies straight into the constant buffer;
* the light-space map's vertical axis: :func:`dt_ndc_to_v` gives GL's v = ½ + ½·ndc_y (texture
  row 0 at the bottom, as a GL render target stores it) and D3D's v = ½ − ½·ndc_y (row 0 at the
  top); both equal difftrans's convention once the map is stored the way that API renders it.

Float literals are printed with 9 significant digits (float32 round-trips exactly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from string import Template

__all__ = ["Dialect", "GLSL", "HLSL", "DIALECTS", "flit"]


def flit(x: float) -> str:
    """A float literal that round-trips float32 and is valid in both languages ("1.0", "2.5e-05")."""
    x = float(x)
    if not math.isfinite(x):
        raise ValueError(f"shader constant: non-finite value {x!r}.")
    s = f"{x:.9g}"
    if "e" in s:
        mant, exp = s.split("e")
        if "." not in mant:
            mant += ".0"
        return f"{mant}e{exp}"
    return s if "." in s else s + ".0"


@dataclass(frozen=True)
class Dialect:
    name: str
    ext: str
    tokens: dict

    # ---- code ----------------------------------------------------------------------------
    def render(self, template: str, **extra) -> str:
        """Fill a template's ``$`` placeholders (unknown placeholders are an error)."""
        return Template(template).substitute({**self.tokens, **extra})

    def vec3(self, v) -> str:
        vals = [float(x) for x in v]
        if len(vals) != 3:
            raise ValueError(f"vec3 constant: need 3 values, got {len(vals)}.")
        return f"{self.tokens['f3']}({', '.join(flit(x) for x in vals)})"

    def const(self, kind: str, name: str, value, comment: str = "") -> str:
        """``kind`` in float|int|f3; ``value`` a number or 3 numbers."""
        if kind == "float":
            lit, typ = flit(value), "float"
        elif kind == "int":
            lit, typ = str(int(value)), "int"
        elif kind == "f3":
            lit, typ = self.vec3(value), self.tokens["f3"]
        else:
            raise ValueError(kind)
        line = f"{self.tokens['const']} {typ} {name} = {lit};"
        return f"{line}  // {comment}" if comment else line

    def const_array(self, name: str, rows, comment: str = "") -> str:
        """A constant array of vec3 (or of vec4, when the rows have 4 values)."""
        rows = list(rows)
        if rows and len(rows[0]) == 4:
            f3 = self.tokens["f4"]
            items = ", ".join(f"{f3}({', '.join(flit(x) for x in r)})" for r in rows)
        else:
            f3 = self.tokens["f3"]
            items = ", ".join(self.vec3(r) for r in rows)
        if self.name == "glsl":
            line = f"const {f3} {name}[{len(rows)}] = {f3}[{len(rows)}]({items});"
        else:
            line = f"static const {f3} {name}[{len(rows)}] = {{ {items} }};"
        return (f"// {comment}\n" if comment else "") + line

    def const_floats(self, name: str, values, comment: str = "") -> str:
        """A constant array of floats (a network's weights, flattened row-major)."""
        vals = [flit(x) for x in values]
        if not vals:
            raise ValueError(f"shader constant {name}: an array needs at least one value.")
        if self.name == "glsl":
            line = f"const float {name}[{len(vals)}] = float[{len(vals)}]({', '.join(vals)});"
        else:
            line = f"static const float {name}[{len(vals)}] = {{ {', '.join(vals)} }};"
        return (f"// {comment}\n" if comment else "") + line

    def uniform(self, typ: str, name: str, comment: str = "") -> str:
        """A uniform of a placeholder type (``f3``, ``m4``, ``float``, ``int``, ``DtLight``)."""
        if typ == "m4":
            t = "mat4" if self.name == "glsl" else "row_major float4x4"
        else:
            t = self.tokens[typ] if typ in ("f2", "f3", "f4", "i2") else typ
        line = f"uniform {t} {name};"
        return f"{line}  // {comment}" if comment else line

    def texture(self, name: str, comment: str) -> str:
        """Declare texture ``dt_<name>`` with its sample/fetch/size helpers."""
        tex = f"dt_{name}"
        if self.name == "glsl":
            return (f"// {comment}\nuniform sampler2D {tex};\n"
                    f"vec4 {tex}_sample(vec2 uv) {{ return textureLod({tex}, uv, 0.0); }}\n"
                    f"vec4 {tex}_fetch(ivec2 ij) {{ return texelFetch({tex}, ij, 0); }}\n"
                    f"ivec2 {tex}_size() {{ return textureSize({tex}, 0); }}\n")
        return (f"// {comment}\nTexture2D<float4> {tex};\nSamplerState {tex}_sampler;\n"
                f"float4 {tex}_sample(float2 uv) {{ return {tex}.SampleLevel({tex}_sampler, uv, 0); }}\n"
                f"float4 {tex}_fetch(int2 ij) {{ return {tex}.Load(int3(ij, 0)); }}\n"
                f"int2 {tex}_size() {{ uint w, h; {tex}.GetDimensions(w, h); return int2(int(w), int(h)); }}\n")

    def prelude(self) -> str:
        if self.name == "glsl":
            return _GLSL_PRELUDE
        return _HLSL_PRELUDE


_GLSL_PRELUDE = """\
const float DT_PI = 3.14159265;
float dt_saturate(float x) { return clamp(x, 0.0, 1.0); }
vec3 dt_saturate(vec3 x) { return clamp(x, 0.0, 1.0); }
vec4 dt_mul(mat4 m, vec4 v) { return m * v; }
// first row, first three columns of a matrix (GLSL indexes m[column][row])
vec3 dt_row0_xyz(mat4 m) { return vec3(m[0][0], m[1][0], m[2][0]); }
// light-space NDC y -> texture v; GL stores a render target's row 0 at the bottom (v = 0)
float dt_ndc_to_v(float ndc_y) { return 0.5 + 0.5 * ndc_y; }
"""

_HLSL_PRELUDE = """\
static const float DT_PI = 3.14159265;
float3 dt_v3(float x) { return float3(x, x, x); }
// first row, first three columns of a matrix (HLSL indexes m[row][column])
float3 dt_row0_xyz(float4x4 m) { return m[0].xyz; }
// light-space NDC y -> texture v; D3D stores a render target's row 0 at the top (v = 0)
float dt_ndc_to_v(float ndc_y) { return 0.5 - 0.5 * ndc_y; }
"""

GLSL = Dialect("glsl", "glsl", {
    "f2": "vec2", "f3": "vec3", "f4": "vec4", "i2": "ivec2", "const": "const",
    "mix": "mix", "saturate": "dt_saturate", "mul": "dt_mul", "v3": "vec3", "float": "float",
    "atan2": "atan",
})

HLSL = Dialect("hlsl", "hlsl", {
    "f2": "float2", "f3": "float3", "f4": "float4", "i2": "int2", "const": "static const",
    "mix": "lerp", "saturate": "saturate", "mul": "mul", "v3": "dt_v3", "float": "(float)",
    "atan2": "atan2",
})

DIALECTS = {"glsl": GLSL, "hlsl": HLSL}
