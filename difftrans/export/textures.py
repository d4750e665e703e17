"""Lookup textures on disk: 16-bit linear PNG + float EXR per table, a manifest, and the way back.

Files per :class:`~difftrans.export.luts.Lut` ``NAME`` (see that module for the tables):

* ``NAME.linear16.png`` — 16-bit RGB, **linear** (no sRGB transfer curve: bind it as a UNORM16
  texture, never as sRGB), storing ``round(value / scale · 65535)``; the shader multiplies the
  sampled value by ``scale`` (``DT_<NAME>_SCALE`` in the generated shaders);
* ``NAME.linear.exr`` — float32 RGB, linear, the values themselves (scale 1).

Both are W×H images with row 0 = v = 0 (upload in file order, no vertical flip); sample them with
bilinear filtering and clamp-to-edge addressing at the coordinates the manifest's ``u``/``v``
entries give (a 3D table is an atlas of slices stacked along v, described by a ``w`` entry and its
``layout``). ``textures.json`` lists each table's files, size, axes (quantity, unit, range,
coordinate formula), value meaning and scale, plus the model's remaining (non-table) constants,
so :func:`reimport` can rebuild the JAX parameters from the folder alone.
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from .. import imageio
from ..errors import FieldError
from ..paramsfile import LoadedParams
from ..render.tables import atlas_table
from .luts import Lut

TEXTURES_FORMAT = "difftrans-textures"
TEXTURES_VERSION = 1
PNG16_MAX = 65535

__all__ = ["TEXTURES_FORMAT", "TEXTURES_VERSION", "texture_files", "write_textures",
           "textures_manifest", "read_png16", "encode_png16", "decode_png16", "reimport",
           "read_texture"]


#: how a 3D table's atlas is laid out (textures.json ``w.layout``; see :mod:`difftrans.render.tables`)
_ATLAS = ("slices along w stacked along v: rows s*{kv} .. s*{kv}+{kv}-1 hold slice s; sample slices "
          "s0 = min(floor(sw), K_w-2) and s0+1 (sw = clamp((z-lo)/(hi-lo),0,1)*(K_w-1)) at "
          "v = (s*{kv} + clamp((y-lo)/(hi-lo),0,1)*({kv}-1) + 0.5)/(K_w*{kv}) and lerp by sw-s0")


def texture_files(lut: Lut) -> dict[str, str]:
    return {"png": f"{lut.name}.linear16.png", "exr": f"{lut.name}.linear.exr"}


def encode_png16(lut: Lut) -> np.ndarray:
    """[H, W, 3] uint16 = round(value / scale · 65535) (values clamped to [0, scale])."""
    q = np.clip(lut.data / lut.scale, 0.0, 1.0) * PNG16_MAX
    return np.round(q).astype(np.uint16)


def decode_png16(img: np.ndarray, scale: float) -> np.ndarray:
    return img.astype(np.float32) / np.float32(PNG16_MAX) * np.float32(scale)


def textures_manifest(lp: LoadedParams, luts: list[Lut]) -> dict:
    """The ``textures.json`` document."""
    table_params = {lut.param for lut in luts if lut.source == "fitted"}
    entries = []
    for lut in luts:
        files = texture_files(lut)
        entries.append({
            "name": lut.name, "param": lut.param, "source": lut.source, "note": lut.note,
            "sampler": f"dt_{lut.name}", "width": lut.width, "height": lut.height, "channels": "RGB",
            "value": lut.value, "colour_space": "linear",
            "png": files["png"], "png_encoding": "16-bit unsigned normalised, linear: value = png / 65535 * scale",
            "exr": files["exr"], "exr_encoding": "float32, linear: value as stored (scale 1)",
            "scale": lut.scale, "filter": "bilinear", "address": "clamp to edge",
            "row_order": "file row 0 is v = 0; upload rows in file order (no vertical flip)",
            "u": lut.u.describe(lut.width), "v": lut.v.describe(lut.v_texels) if lut.v else None,
            **({"w": lut.w.describe(lut.w_texels) | {"layout": _ATLAS.format(kv=lut.v_texels)}}
               if lut.w else {}),
        })
    constants = {k: v.tolist() for k, v in lp.flat.items() if k not in table_params}
    return {"format": TEXTURES_FORMAT, "version": TEXTURES_VERSION, "model": lp.model.name,
            "options": lp.doc.get("options", {}), "terms": lp.doc.get("terms", {}),
            "eta": lp.eta, "boundary": lp.doc.get("boundary"), "units": lp.doc.get("units"),
            "textures": entries, "constants": constants,
            "params_format": {"format": lp.doc.get("format"), "version": lp.doc.get("version")}}


def write_textures(lp: LoadedParams, luts: list[Lut], folder: str) -> list[str]:
    """Write every table (PNG16 + EXR) and ``textures.json`` into ``folder`` (atomic per file)."""
    names = []
    for lut in luts:
        files = texture_files(lut)
        imageio.write_png(os.path.join(folder, files["png"]), encode_png16(lut))
        imageio.write_exr(os.path.join(folder, files["exr"]), lut.data,
                          attributes={"difftrans_param": lut.param, "difftrans_scale": repr(lut.scale)})
        names += [files["png"], files["exr"]]
    imageio.write_json(os.path.join(folder, "textures.json"), textures_manifest(lp, luts))
    return names + ["textures.json"]


# ---------------------------------------------------------------------------------------------
# reading back
# ---------------------------------------------------------------------------------------------


def _unfilter(raw: bytes, h: int, stride: int, bpp: int) -> np.ndarray:
    out = np.zeros((h, stride), np.uint8)
    prev = np.zeros(stride, np.int32)
    pos = 0
    for y in range(h):
        ftype = raw[pos]
        line = np.frombuffer(raw[pos + 1:pos + 1 + stride], np.uint8).astype(np.int32)
        pos += 1 + stride
        cur = np.zeros(stride, np.int32)
        if ftype == 0:
            cur = line
        elif ftype == 2:
            cur = (line + prev) & 0xFF
        else:  # 1 (sub), 3 (average), 4 (Paeth) depend on the bytes to the left: byte loop
            for i in range(stride):
                a = cur[i - bpp] if i >= bpp else 0
                b = prev[i]
                c = prev[i - bpp] if i >= bpp else 0
                if ftype == 1:
                    pred = a
                elif ftype == 3:
                    pred = (a + b) // 2
                elif ftype == 4:
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if (pa <= pb and pa <= pc) else (b if pb <= pc else c)
                else:
                    raise FieldError("png", f"unknown filter type {ftype}.")
                cur[i] = (line[i] + pred) & 0xFF
        out[y] = cur
        prev = cur
    return out


def read_png16(path: str) -> np.ndarray:
    """Read a non-interlaced 16-bit grey/RGB/RGBA PNG as [H, W, C] uint16 (Pillow reads 16-bit
    colour PNGs as 8 bits).

    Raises:
        FieldError: not a PNG, not 16-bit, interlaced, truncated or corrupt.
    """
    with open(path, "rb") as f:
        blob = f.read()
    if blob[:8] != b"\x89PNG\r\n\x1a\n":
        raise FieldError("png", f"{path!r} is not a PNG file.")
    pos, idat, hdr = 8, [], None
    while pos < len(blob):
        if pos + 12 > len(blob) or pos + 12 + struct.unpack(">I", blob[pos:pos + 4])[0] > len(blob):
            raise FieldError("png", f"{path!r} is truncated (a chunk at byte {pos} runs past the "
                             f"end of the file's {len(blob):,} bytes); export the textures again.")
        (n,) = struct.unpack(">I", blob[pos:pos + 4])
        tag = blob[pos + 4:pos + 8]
        data = blob[pos + 8:pos + 8 + n]
        if zlib.crc32(tag + data) & 0xFFFFFFFF != struct.unpack(">I", blob[pos + 8 + n:pos + 12 + n])[0]:
            raise FieldError("png", f"{path!r}: bad CRC in chunk {tag!r}.")
        if tag == b"IHDR":
            hdr = struct.unpack(">IIBBBBB", data)
        elif tag == b"IDAT":
            idat.append(data)
        elif tag == b"IEND":
            break
        pos += 12 + n
    if hdr is None:
        raise FieldError("png", f"{path!r} has no IHDR chunk.")
    w, h, depth, ctype, _, _, interlace = hdr
    if depth != 16 or interlace != 0 or ctype not in (0, 2, 6):
        raise FieldError("png", f"{path!r}: expected a non-interlaced 16-bit grey/RGB/RGBA PNG "
                         f"(depth {depth}, colour type {ctype}, interlace {interlace}).")
    c = {0: 1, 2: 3, 6: 4}[ctype]
    try:
        raw = zlib.decompress(b"".join(idat))
    except zlib.error as exc:
        raise FieldError("png", f"{path!r}: its image data does not decompress ({exc}); export "
                         "the textures again.") from None
    if len(raw) != h * (1 + w * c * 2):
        raise FieldError("png", f"{path!r}: its image data holds {len(raw):,} bytes, not the "
                         f"{h * (1 + w * c * 2):,} of a {w}x{h} image; export the textures again.")
    rows = _unfilter(raw, h, w * c * 2, c * 2)
    return rows.view(">u2").reshape(h, w, c).astype(np.uint16)


def read_texture(folder: str, entry: dict, source: str = "png") -> np.ndarray:
    """[H, W, 3] float32 values of one manifest entry, from its PNG (decoded with the scale) or EXR."""
    if source == "png":
        img = read_png16(os.path.join(folder, entry["png"]))
        return decode_png16(img[..., :3], entry["scale"])
    if source == "exr":
        img, _ = imageio.read_exr(os.path.join(folder, entry["exr"]))
        return img[..., :3].astype(np.float32)
    raise FieldError("source", f"use 'png' or 'exr', got {source!r}.")


_MANIFEST_KEYS = ("constants", "textures", "params_format", "model", "options", "terms", "eta",
                  "boundary", "units")
_ENTRY_KEYS = ("name", "param", "source", "width", "height", "v")


def _check_manifest(man, path: str, source: str) -> None:
    """The fields :func:`reimport` reads are there, with the right kinds (else a FieldError
    naming textures.json and what is missing, before any texture is read)."""
    if not isinstance(man, dict):
        raise FieldError("textures.json", f"expected a JSON object, got {type(man).__name__}.")
    if man.get("format") != TEXTURES_FORMAT or man.get("version") != TEXTURES_VERSION:
        raise FieldError("textures.json", f"expected {TEXTURES_FORMAT} v{TEXTURES_VERSION}, got "
                         f"{man.get('format')!r} v{man.get('version')!r}.")
    fix = "export the textures again"
    missing = [k for k in _MANIFEST_KEYS if k not in man]
    if missing:
        raise FieldError("textures.json", f"{path!r} has no {', '.join(missing)}; {fix}.")
    pf = man["params_format"]
    if not (isinstance(pf, dict) and "format" in pf and "version" in pf):
        raise FieldError("textures.json", f"params_format: expected {{format, version}}, got "
                         f"{pf!r}; {fix}.")
    if not isinstance(man["constants"], dict):
        raise FieldError("textures.json", f"constants: expected an object; {fix}.")
    if not isinstance(man["textures"], list):
        raise FieldError("textures.json", f"textures: expected a list; {fix}.")
    file_keys = {"png": ("png", "scale"), "exr": ("exr",)}.get(source, ())
    for i, e in enumerate(man["textures"]):
        gone = ([k for k in _ENTRY_KEYS + file_keys if k not in e] if isinstance(e, dict)
                else ["(not an object)"])
        if gone:
            raise FieldError("textures.json", f"textures[{i}] has no {', '.join(gone)}; {fix}.")


def reimport(folder: str, source: str = "png"):
    """Rebuild the JAX model, parameters and precomputed tables from an exported textures folder.

    Returns:
        (model, params, tables): ``tables`` {term name: array} holds the tables the model would
        otherwise compute itself (the profile-based pre-integrated LUT); render with
        ``aux = model.prepare(params, buffers) | tables`` and ``model(params, buffers, light, aux)``.

    Raises:
        FieldError: not a textures manifest (unreadable JSON, another format, a missing field),
            a corrupt PNG, or a table of the wrong size.
    """
    import json

    import jax.numpy as jnp

    from ..paramsfile import parse_params

    path = os.path.join(folder, "textures.json")
    try:
        with open(path, encoding="utf-8") as f:
            man = json.load(f)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, UnicodeDecodeError (binary)
        raise FieldError("textures.json", f"{path!r} is not readable JSON ({exc}); give a folder "
                         "that `difftrans export --format textures` wrote.") from None
    _check_manifest(man, path, source)
    flat = dict(man["constants"])
    computed = {}
    for e in man["textures"]:
        data = read_texture(folder, e, source)
        if data.shape[:2] != (e["height"], e["width"]):
            raise FieldError("textures.json", f"{e['name']} is {data.shape[1]}x{data.shape[0]}, "
                             f"the manifest says {e['width']}x{e['height']}.")
        if e.get("w"):
            table = atlas_table(data, e["w"]["texels"])
        else:
            table = data[0] if e["v"] is None else np.transpose(data, (1, 0, 2))
        if e["source"] == "fitted":
            flat[e["param"]] = table.tolist()
        else:
            computed[e["param"].split(".")[0]] = jnp.asarray(table, jnp.float32)
    doc = {"format": man["params_format"]["format"], "version": man["params_format"]["version"],
           "model": man["model"], "options": man["options"], "terms": man["terms"], "params": flat,
           "eta": man["eta"], "boundary": man["boundary"], "units": man["units"]}
    lp = parse_params(doc, path=path)
    return lp.model, lp.params, computed
