"""Bad user input is an :class:`~difftrans.errors.InputError`, never a plain ValueError/KeyError.

The command line exits 2 only for an InputError (and OSErrors about the user's paths); a plain
``ValueError`` or ``KeyError`` reaching it is a bug (exit 1, with a log). So:

- a scan of every module of the package: no ``ValueError(...)`` / ``KeyError(...)`` whose message
  starts like an input message (``steps: ...``, ``params['x.y']: ...``, ``--res: ...``, an
  f-string such as ``f"{field}: ..."``): those raise :class:`~difftrans.errors.FieldError` (or
  InputError) instead; a self-check proves the scanner finds such a raise;
- behaviour through the public API: a binary or garbled params.json, textures.json or scene .toml,
  an unreadable mesh file, an unknown model, option, material or light name raise InputErrors that
  name the file or field; an unusable cache folder is an EnvironmentProblem, not an InputError.
"""

from __future__ import annotations

import ast
import json
import re
from pathlib import Path

import pytest

from difftrans.errors import EnvironmentProblem, FieldError, InputError

PKG = Path(__file__).resolve().parents[1] / "difftrans"

#: the leading text of an input message: a field (``steps``, ``mesh.path``, ``params[X]``,
#: ``lights[X].name``, ``X.shape`` where X is an f-string placeholder) or a flag, then ": "
FIELD_LIKE = re.compile(r"^(?:--[\w-]+|[A-Za-z_][\w.\[\]-]*): ")

#: plain ValueErrors that look like input messages but guard the package's own invariants (a term
#: kind added without its shader or table hooks: every registered kind has both, so no params.json
#: reaches them), as (file, the message's leading text with placeholders as X)
INTERNAL = {
    ("difftrans/export/shaders.py", "params[X]: the term's shader reads a table its kind does not "),
    ("difftrans/export/shaders.py", "terms.X: term kind X has no shader exporter."),
}

_PLAIN = ("ValueError", "KeyError")


def _text(node: ast.AST) -> list[str]:
    """The literal message text(s) an expression can produce, f-string placeholders as ``X``
    (both branches of a conditional; the left of ``+`` / ``%``; a call's first argument, e.g. a
    message helper ``_faces_message(f"mesh.path: ...", ...)``, or the string ``.format`` is
    called on)."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.JoinedStr):
        return ["".join(v.value if isinstance(v, ast.Constant) else "X" for v in node.values)]
    if isinstance(node, ast.IfExp):
        return _text(node.body) + _text(node.orelse)
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add | ast.Mod):
        return _text(node.left)
    if isinstance(node, ast.Call):
        out = _text(node.func.value) if isinstance(node.func, ast.Attribute) else []
        return out + (_text(node.args[0]) if node.args else [])
    return []


def field_like_raises(source: str, name: str = "<snippet>") -> list[tuple[str, int, str]]:
    """(file, line, message text) of every ``ValueError(...)`` / ``KeyError(...)`` built with an
    input-looking message in ``source``."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in _PLAIN and node.args):
            for text in _text(node.args[0]):
                if FIELD_LIKE.match(text):
                    out.append((name, node.lineno, text))
    return sorted(out)


def _package_raises() -> list[tuple[str, int, str]]:
    out = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(PKG.parent).as_posix()
        out += field_like_raises(path.read_text(encoding="utf-8"), rel)
    return out


def test_scanner_finds_field_like_plain_raises():
    snippet = '''
def f(x, key, field_):
    if x:
        raise ValueError(f"steps: must be >= 1, got {x}.")
    if key:
        raise KeyError(f"params[{key!r}]: missing.")
    if field_:
        raise ValueError(f"{field_}: has no faces.")
    raise ValueError("--res: too large." if x else "fine")
    raise ValueError(_message(f"mesh.path: {x!r} has", 3))
    err = ValueError("mesh.uv: no UVs.")
    raise ValueError("--scene: {}".format(x))
    # not input messages: no field first, not a plain error, or no literal message
    raise ValueError("key mismatch")
    raise ValueError(f"model {x} needs passes that were not built.")
    raise ValueError(kind)
    raise FieldError("steps", "must be >= 1.")
    raise InputError("steps: must be >= 1.")
'''
    found = field_like_raises(snippet)
    assert [(line, text.split(":")[0]) for _, line, text in found] == [
        (4, "steps"), (6, "params[X]"), (8, "X"), (9, "--res"), (10, "mesh.path"), (11, "mesh.uv"),
        (12, "--scene")]


def test_no_plain_valueerror_or_keyerror_for_input():
    found = _package_raises()
    bad = [f"{f}:{line}: {text[:70]!r}" for f, line, text in found
           if not any(f == g and text.startswith(t) for g, t in INTERNAL)]
    assert bad == [], ("plain ValueError/KeyError with an input message (raise FieldError(field, "
                       "detail) or InputError instead):\n" + "\n".join(bad))


def test_internal_allowlist_is_current():
    """Every INTERNAL entry still matches a raise (a converted or removed one leaves the list)."""
    found = _package_raises()
    stale = [e for e in INTERNAL if not any(f == e[0] and t.startswith(e[1]) for f, _, t in found)]
    assert stale == []


# ---- behaviour -------------------------------------------------------------------------------

#: a PNG given by mistake: its first byte (0x89) is not UTF-8 text
BINARY = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4


@pytest.mark.parametrize("content", [BINARY, b'{"format": "difftrans-params", "model": ',
                                     b"[" * 100_000, b'{"x": 1' + b"0" * 5000 + b"}"],
                         ids=["binary", "truncated", "deep", "huge_int"])
def test_unreadable_params_json_is_an_input_error(tmp_path, content):
    from difftrans.paramsfile import load_params

    path = tmp_path / "params.json"
    path.write_bytes(content)
    with pytest.raises(FieldError, match=r"^params: .*params\.json.* is not readable JSON") as exc:
        load_params(str(path))
    assert exc.value.field == "params" and "difftrans fit" in str(exc.value)


def test_params_document_errors_are_field_errors():
    from difftrans.paramsfile import parse_params

    with pytest.raises(FieldError) as exc:
        parse_params({"format": "difftrans-params", "version": 1, "model": "nope", "options": {},
                      "terms": {}, "params": {}, "eta": 1.3, "boundary": {"type": "index_matched"},
                      "units": {"length": "mm"}})
    assert exc.value.field == "model" and "unknown model 'nope'" in str(exc.value)
    with pytest.raises(FieldError, match=r"^options: model wrap: unknown option\(s\) colour") as exc:
        parse_params({"format": "difftrans-params", "version": 1, "model": "wrap",
                      "options": {"colour": "red"}, "terms": {}, "params": {}, "eta": 1.3,
                      "boundary": {"type": "index_matched"}, "units": {"length": "mm"}})
    assert exc.value.field == "options"


@pytest.mark.parametrize("content,match", [
    (BINARY, r"is not a TOML text file \(byte 0x89 at offset 0"),
    (b"[mesh\nshape = 'sphere'\n", r"is not valid TOML"),
    (b"a = " + b"[" * 100_000, r"nests its tables or arrays too deeply"),
], ids=["binary", "garbled", "deep"])
def test_unreadable_scene_toml_is_an_input_error(tmp_path, content, match):
    from difftrans.scene import SceneError, load_scene

    path = tmp_path / "scene.toml"
    path.write_bytes(content)
    with pytest.raises(SceneError, match=match) as exc:
        load_scene(str(path))
    assert isinstance(exc.value, InputError) and str(path) in str(exc.value)


def test_unknown_material_is_an_input_error(tmp_path):
    from difftrans.materials import preset
    from difftrans.scene import load_scene

    with pytest.raises(FieldError, match=r"^material\.preset: unknown material 'skin3'"):
        preset("skin3")
    path = tmp_path / "scene.toml"
    path.write_text('[mesh]\nshape = "sphere"\nradius = 10.0\nsubdivisions = 1\nuv = "spherical"\n\n'
                    '[material]\npreset = "skin3"\n\n[[lights]]\nposition = [0.0, 0.0, 100.0]\n')
    with pytest.raises(InputError, match=r"^material\.preset: unknown material 'skin3'.*skin1"):
        load_scene(str(path))


def test_unknown_model_option_and_kind_are_input_errors():
    from difftrans.render.registry import kind, make_model, option_strings

    with pytest.raises(FieldError, match=r"^model: unknown model 'nope'") as exc:
        make_model("nope")
    assert exc.value.field == "model"
    with pytest.raises(InputError, match=r"^model wrap: unknown option\(s\) nope"):
        make_model("wrap", nope=1)
    with pytest.raises(FieldError, match=r"^ramp_size: ") as exc:
        make_model("depthmap", ramp_size="abc")
    assert exc.value.field == "ramp_size"
    with pytest.raises(InputError, match="expected key=value, got 'nonsense'"):
        option_strings(["nonsense"])
    with pytest.raises(InputError, match="term kind: unknown kind 'bogus'"):
        kind("bogus")


def test_unknown_light_is_an_input_error():
    from difftrans.scene import scene_from_dict

    sc = scene_from_dict({"mesh": {"shape": "sphere", "radius": 10.0, "subdivisions": 1,
                                   "uv": "spherical"},
                          "lights": [{"position": [0.0, 0.0, 100.0]}]})
    with pytest.raises(InputError, match=r"no light named 'nobody'; lights: \['light0'\]"):
        sc.light("nobody")


def test_unreadable_mesh_files_are_input_errors(tmp_path):
    from difftrans.meshes import load_mesh_file

    stl = tmp_path / "m.stl"
    stl.write_bytes(b"\0" * 80 + (1000).to_bytes(4, "little") + b"\0" * 10)
    with pytest.raises(FieldError, match=r"^mesh\.path: .*m\.stl.* is not a valid binary STL") as exc:
        load_mesh_file(str(stl))
    assert exc.value.field == "mesh.path"
    obj = tmp_path / "m.obj"
    obj.write_bytes(BINARY)
    with pytest.raises(FieldError, match=r"^mesh\.path: .*m\.obj.* is not a text \.obj file"):
        load_mesh_file(str(obj))


def test_mesh_limits_are_field_errors():
    from difftrans.meshes import builtin, check_shape_params

    with pytest.raises(FieldError, match=r"^mesh\.shape: unknown built-in 'blob'") as exc:
        check_shape_params("blob", {})
    assert exc.value.field == "mesh.shape"
    with pytest.raises(FieldError, match=r"^mesh\.minor_radius: must be smaller") as exc:
        check_shape_params("torus", {"major_radius": 5.0, "minor_radius": 6.0})
    with pytest.raises(FieldError, match=r"^mesh\.sections, mesh\.tube_sections: torus would have"):
        builtin("torus", sections=1024, tube_sections=512)


def test_garbled_textures_manifest_is_an_input_error(tmp_path):
    from difftrans.export import reimport
    from difftrans.export.textures import TEXTURES_FORMAT, TEXTURES_VERSION

    (tmp_path / "textures.json").write_bytes(BINARY)
    with pytest.raises(FieldError, match=r"^textures\.json: .* is not readable JSON"):
        reimport(str(tmp_path))
    (tmp_path / "textures.json").write_text(json.dumps(
        {"format": TEXTURES_FORMAT, "version": TEXTURES_VERSION, "textures": []}))
    with pytest.raises(FieldError, match=r"^textures\.json: .* has no constants, params_format"):
        reimport(str(tmp_path))


def test_truncated_png16_is_an_input_error(tmp_path):
    from difftrans.export import read_png16

    png = tmp_path / "t.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n" + (13).to_bytes(4, "big") + b"IHDR" + b"\0" * 5)
    with pytest.raises(FieldError, match=r"^png: .*t\.png.* is truncated"):
        read_png16(str(png))


def test_unusable_cache_folder_is_an_environment_problem(tmp_path, monkeypatch):
    from difftrans import cache

    f = tmp_path / "cachefile"
    f.write_text("keep")
    monkeypatch.setenv("DIFFTRANS_CACHE", str(f))
    with pytest.raises(EnvironmentProblem, match=r"^DIFFTRANS_CACHE: .* is a file") as exc:
        cache.cache_root()
    assert exc.value.what == "DIFFTRANS_CACHE" and not isinstance(exc.value, ValueError)
