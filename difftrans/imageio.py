"""Image files: float EXR (OpenEXR 3.x), tone-mapped PNG previews, atomic writes.

Conventions: images are NumPy ``[H, W, C]`` float32, linear radiance, row 0 at the top (Mitsuba's
film convention). Every writer goes through :func:`atomic_write` (temporary file in the target
folder, then ``os.replace``), so a crash never leaves a half-written file under the final name.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable

import numpy as np

__all__ = ["atomic_write", "write_exr", "read_exr", "write_png", "tonemap", "write_json",
           "srgb_encode", "false_colour"]


def atomic_write(path: str, writer: Callable[[str], None], suffix: str | None = None) -> str:
    """Call ``writer(tmp_path)`` then rename ``tmp_path`` to ``path``; remove it on failure."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    suffix = suffix if suffix is not None else os.path.splitext(path)[1]
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=suffix, dir=folder)
    os.close(fd)
    # mkstemp creates 0600 files; give the final file the usual permissions (0666 minus umask)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        writer(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def write_json(path: str, obj) -> str:
    def w(tmp):
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=2, sort_keys=False, default=_json_default)
            f.write("\n")
    return atomic_write(path, w)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_exr(path: str, image: np.ndarray, attributes: dict[str, str] | None = None) -> str:
    """Write ``[H, W]``, ``[H, W, 1|3|4]`` float32 as an EXR (ZIP compressed), atomically.

    Args:
        attributes: extra string header attributes (e.g. a cache key), read back by :func:`read_exr`.
    """
    import OpenEXR

    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 2, 3, 4):
        raise ValueError(f"write_exr: expected [H, W, 1..4], got shape {img.shape}.")
    names = {1: "Y", 2: "YA", 3: "RGB", 4: "RGBA"}[img.shape[2]]
    channels = {n: np.ascontiguousarray(img[..., i]) for i, n in enumerate(names)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (attributes or {}).items():
        header[k] = str(v)

    def w(tmp):
        with OpenEXR.File(header, channels) as f:
            f.write(tmp)

    return atomic_write(path, w, suffix=".exr")


def read_exr(path: str) -> tuple[np.ndarray, dict]:
    """Read an EXR as ``([H, W, C] float32, header dict)``; channels ordered R, G, B, A / Y.

    Raises:
        OSError / RuntimeError: unreadable or truncated file.
    """
    import OpenEXR

    with OpenEXR.File(path, separate_channels=True) as f:
        ch = f.channels()
        header = dict(f.header())
        if any(c in ch for c in ("R", "G", "B")):
            order = [c for c in ("R", "G", "B", "A") if c in ch]
        else:  # luminance (+ alpha) images; anything else in name order
            order = [c for c in ("Y", "A") if c in ch] or sorted(ch)
        img = np.stack([np.array(ch[c].pixels, dtype=np.float32) for c in order], axis=-1)
    return img, header


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (IEC 61966-2-1)."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def tonemap(image: np.ndarray, exposure: float | None = None) -> np.ndarray:
    """Linear radiance -> 8-bit sRGB with a fixed exposure (default: the 99th percentile of the
    non-zero pixels maps to 1)."""
    rgb = np.asarray(image, np.float32)[..., :3]
    if exposure is None:
        nz = rgb[rgb.max(-1) > 0]
        p = float(np.percentile(nz.max(-1), 99)) if nz.size else 1.0
        exposure = 1.0 / p if p > 0 else 1.0
    return (srgb_encode(rgb * exposure) * 255.0 + 0.5).astype(np.uint8)


def false_colour(values: np.ndarray, mask: np.ndarray | None = None, cmap: str = "viridis",
                 vmin: float | None = None, vmax: float | None = None) -> np.ndarray:
    """A scalar [H, W] map -> [H, W, 3] uint8 with a matplotlib colour map (masked pixels black)."""
    import matplotlib

    v = np.asarray(values, float)
    m = np.isfinite(v) if mask is None else (np.asarray(mask, bool) & np.isfinite(v))
    lo = vmin if vmin is not None else (float(v[m].min()) if m.any() else 0.0)
    hi = vmax if vmax is not None else (float(v[m].max()) if m.any() else 1.0)
    t = np.clip((v - lo) / (hi - lo if hi > lo else 1.0), 0, 1)
    rgb = matplotlib.colormaps[cmap](np.where(m, t, 0.0))[..., :3]
    rgb[~m] = 0
    return (rgb * 255 + 0.5).astype(np.uint8)


def write_png(path: str, image: np.ndarray) -> str:
    """Write uint8 ``[H, W, 3|4]`` (or float in [0, 1]) as PNG, atomically. 16-bit if uint16."""
    from PIL import Image

    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        img = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)

    def w(tmp):
        if img.dtype == np.uint16:
            _write_png16(tmp, img)
        else:
            Image.fromarray(img).save(tmp, format="PNG")

    return atomic_write(path, w, suffix=".png")


def _write_png16(path: str, img: np.ndarray):
    """16-bit RGB(A) PNG (Pillow cannot write 16-bit colour)."""
    import struct
    import zlib

    h, w = img.shape[:2]
    c = 1 if img.ndim == 2 else img.shape[2]
    ctype = {1: 0, 3: 2, 4: 6}[c]
    data = np.asarray(img, ">u2").reshape(h, w * c)
    raw = b"".join(b"\x00" + row.tobytes() for row in data)

    def chunk(tag, payload):
        return (struct.pack(">I", len(payload)) + tag + payload
                + struct.pack(">I", zlib.crc32(tag + payload) & 0xFFFFFFFF))

    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n")
        f.write(chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, ctype, 0, 0, 0)))
        f.write(chunk(b"IDAT", zlib.compress(raw, 6)))
        f.write(chunk(b"IEND", b""))
