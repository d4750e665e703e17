"""Lookup tables as textures: a term's fitted (or computed) table with the quantity each axis
indexes, ready for export as a texture (see :mod:`difftrans.export.luts` and
:mod:`difftrans.export.textures`).

Layout: data ``[rows, cols, 3]`` float32 linear values; a 1D ramp [K, 3] is a K×1 image (one
row, u = the ramp's quantity); a 2D table [K_u, K_v, 3] is stored with columns = its first axis
(u) and rows = its second (v), **row 0 = v = 0**. Texel k of an axis sits at lo + k·(hi −
lo)/(K − 1), so ``u = (clamp((x − lo)/(hi − lo), 0, 1)·(K − 1) + ½)/K`` with bilinear filtering and
clamp-to-edge addressing reproduces :func:`~difftrans.render.ramps.ramp_lookup` exactly.

A 3D table [K_u, K_v, K_w, 3] is stored as an **atlas** of its K_w slices along w stacked along
v: K_u columns × K_w·K_v rows, rows s·K_v … s·K_v + K_v − 1 holding slice s (row 0 = v = 0 of
slice 0). A shader samples it with two bilinear taps, at v_s = (s·K_v + clamp((y − lo)/(hi −
lo), 0, 1)·(K_v − 1) + ½)/(K_w·K_v) for the slices s0 and s0 + 1 around w, and lerps between
them (the taps never reach across a slice's edge), which is trilinear interpolation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import FieldError
from .term import Axis

__all__ = ["Lut", "lut_value_scale", "param_tables", "table_of", "atlas_table"]


@dataclass(frozen=True)
class Lut:
    """A lookup texture.

    Attributes:
        name: file and shader stem, ``<term>_<field>`` (the sampler is ``dt_<name>``).
        param: the params.json entry it comes from (``term.field``).
        data: [rows, cols, 3] float32 linear values (row 0 = v = 0).
        u: the axis along columns; v: along rows (None for a K×1 ramp).
        w: the slice axis of a 3D table stored as an atlas (None for 1D and 2D tables).
        w_texels: K_w, its number of slices (0 without w).
        value: what the texel values mean (quantity, unit).
        source: ``fitted`` (the parameter itself) or ``computed`` (from fitted parameters).
        note: how it was computed, for the manifest.
    """

    name: str
    param: str
    data: np.ndarray
    u: Axis
    v: Axis | None
    value: str
    source: str = "fitted"
    note: str = ""
    w: Axis | None = None
    w_texels: int = 0

    @property
    def v_texels(self) -> int:
        """Texels along v (per slice for an atlas)."""
        return self.height // max(self.w_texels, 1)

    @property
    def width(self) -> int:
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        return int(self.data.shape[0])

    @property
    def scale(self) -> float:
        return lut_value_scale(self.data)

    def table(self) -> np.ndarray:
        """The values in the JAX parameter layout: [K, 3] for a ramp, [K_u, K_v, 3] for a 2D table."""
        if self.v is None:
            return self.data[0]
        if self.w is not None:
            return atlas_table(self.data, self.w_texels)
        return np.transpose(self.data, (1, 0, 2))


def lut_value_scale(data: np.ndarray) -> float:
    """The scale s a 16-bit PNG stores values by (png = round(value / s · 65535)): the largest
    value, so the full 16-bit range is used; 1 for an all-zero table."""
    m = float(np.max(data)) if np.size(data) else 0.0
    return m if m > 0 else 1.0


def table_of(name: str, param: str, values, axes: tuple, value: str, source: str = "fitted",
             note: str = "") -> Lut:
    """A :class:`Lut` from values in the parameter layout ([K, 3] over one axis, [K_u, K_v, 3]
    over two, [K_u, K_v, K_w, 3] over three: an atlas of the K_w slices stacked along v)."""
    arr = np.asarray(values, np.float32)
    if len(axes) == 1:
        return Lut(name, param, arr[None, :, :], axes[0], None, value, source, note)
    if len(axes) == 2:
        return Lut(name, param, np.transpose(arr, (1, 0, 2)).copy(), axes[0], axes[1], value,
                   source, note)
    if len(axes) == 3:
        ku, kv, kw = arr.shape[:3]
        data = np.transpose(arr, (2, 1, 0, 3)).reshape(kw * kv, ku, arr.shape[3]).copy()
        return Lut(name, param, data, axes[0], axes[1], value, source, note, axes[2], kw)
    raise FieldError(param, f"a lookup table has one, two or three axes, got {len(axes)}.")


def atlas_table(data: np.ndarray, slices: int) -> np.ndarray:
    """The [K_u, K_v, K_w, 3] table of an atlas image [K_w·K_v, K_u, 3] of ``slices`` = K_w."""
    rows, ku, c = data.shape
    return np.transpose(np.asarray(data).reshape(slices, rows // slices, ku, c), (2, 1, 0, 3))


def param_tables(term, params) -> list[Lut]:
    """The default tables of a term: one per parameter declared with axes, named ``<term>_<field>``."""
    out = []
    for field, spec in term.fields().items():
        if spec.axes:
            out.append(table_of(f"{term.name}_{field}", f"{term.name}.{field}", getattr(params, field),
                                spec.axes, f"{spec.meaning}, {spec.unit}"))
    return out
