"""Every lookup table a fitted model samples, as texture-ready arrays with their indexing.

A :class:`Lut` is one texture: ``data [rows, cols, 3]`` float32 linear values, the quantity each
axis stands for and its range, and how a shader turns that quantity into a texture coordinate
(:func:`difftrans.render.ramps.texture_coord`: texel k sits at lo + k·(hi − lo)/(K − 1), so
``u = (clamp((x − lo)/(hi − lo), 0, 1)·(K − 1) + ½)/K`` with bilinear filtering and clamp-to-edge
addressing reproduces :func:`~difftrans.render.ramps.ramp_lookup` exactly).

Tables per model (``term.field`` names follow params.json):

* wrap ``baked``: ``wrap.ramp`` [K, 3] over n·l ∈ [−1, 1] (albedo folded in; radiance = ramp/π·E);
* depth-map transmission ``ramp``: ``transmission.ramp`` [K, 3] over thickness t ∈ [0, t_max] mm;
* fog ``ramp``: ``fog.extinction`` and ``fog.inscatter`` [K, 3], ``ramp_add``: ``fog.ramp``, over
  view thickness t ∈ [0, t_max] mm;
* pre-integrated: ``preintegrated.table`` [K_nl, K_κ, 3] over (n·l ∈ [−1, 1], κ ∈ [0, κ_max] mm⁻¹):
  the fitted grid, or for ``lut = profile`` the table the JAX model computes from the fitted
  profile (its ``prepare``, i.e. :func:`~difftrans.render.preintegrated.penner_lut` × albedo).

Image layout: a ramp is a K×1 image (one row, u = the ramp's quantity); the 2D table is stored
with columns = n·l (u) and rows = κ, **row 0 = κ = 0 at v = 0**: upload the rows in file order
(no vertical flip). The analytic forms (wrap/energy, exp/burley transmission, physical fog,
Gaussian/Burley TSD) need no table: their constants are inlined in the shaders.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .params import LoadedParams

__all__ = ["Lut", "Axis", "model_luts", "lut_by_param", "lut_value_scale"]


@dataclass(frozen=True)
class Axis:
    """One texture axis: the shaded quantity it indexes, its unit and the [lo, hi] it spans."""

    quantity: str
    unit: str
    lo: float
    hi: float

    def describe(self, texels: int) -> dict:
        return {"quantity": self.quantity, "unit": self.unit, "range": [self.lo, self.hi],
                "texels": texels,
                "coord": f"(clamp((x - {self.lo!r}) / ({self.hi!r} - {self.lo!r}), 0, 1) * "
                         f"({texels} - 1) + 0.5) / {texels}"}


@dataclass(frozen=True)
class Lut:
    """A lookup texture.

    Attributes:
        name: file and shader stem, ``<term>_<field>`` (the sampler is ``dt_<name>``).
        param: the params.json entry it comes from (``term.field``).
        data: [rows, cols, 3] float32 linear values (row 0 = v = 0).
        u: the axis along columns; v: along rows (None for a K×1 ramp).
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
        return np.transpose(self.data, (1, 0, 2))


def lut_value_scale(data: np.ndarray) -> float:
    """The scale s a 16-bit PNG stores values by (png = round(value / s · 65535)): the largest
    value, so the full 16-bit range is used; 1 for an all-zero table."""
    m = float(np.max(data)) if np.size(data) else 0.0
    return m if m > 0 else 1.0


def _ramp(name, param, values, axis: Axis, value: str, source="fitted", note="") -> Lut:
    arr = np.asarray(values, np.float32)
    return Lut(name, param, arr[None, :, :], axis, None, value, source, note)


def model_luts(lp: LoadedParams) -> list[Lut]:
    """The lookup textures of a loaded model (empty for purely analytic models)."""
    out: list[Lut] = []
    for t in lp.model.terms:
        p = lp.params[t.name]
        o = t.options
        tn = t.name
        if tn == "wrap" and o.get("variant") == "baked":
            out.append(_ramp(f"{tn}_ramp", f"{tn}.ramp", p.ramp, Axis("n_dot_l", "cosine", -1.0, 1.0),
                             "baked wrap lighting f(n.l), albedo folded in (radiance = f/pi * E), unitless"))
        elif tn == "transmission" and o.get("profile") == "ramp":
            out.append(_ramp(f"{tn}_ramp", f"{tn}.ramp", p.ramp,
                             Axis("thickness", "mm", 0.0, float(o["t_max"])),
                             "transmittance T(t) (radiance = T/pi * E), unitless"))
        elif tn == "fog" and o.get("form") == "ramp":
            ax = Axis("view_thickness", "mm", 0.0, float(o["t_max"]))
            out.append(_ramp(f"{tn}_extinction", f"{tn}.extinction", p.extinction, ax,
                             "extinction F_ex(t) = share of the backdrop radiance L0 that passes, unitless"))
            out.append(_ramp(f"{tn}_inscatter", f"{tn}.inscatter", p.inscatter, ax,
                             "in-scattered radiance per unit irradiance L_in/E, 1/sr"))
        elif tn == "fog" and o.get("form") == "ramp_add":
            out.append(_ramp(f"{tn}_ramp", f"{tn}.ramp", p.ramp,
                             Axis("view_thickness", "mm", 0.0, float(o["t_max"])),
                             "added radiance per unit irradiance (L = L0 + E * ramp), 1/sr"))
        elif tn == "preintegrated":
            if o.get("lut") == "grid":
                table, source, note = np.asarray(p.table, np.float32), "fitted", ""
            else:
                table = np.asarray(t.prepare(p, None), np.float32)
                source = "computed"
                note = (f"penner_lut of the fitted {o.get('kernel')} profile "
                        f"({'d' if o.get('kernel') == 'burley' else 'variances, weights'}) times albedo, "
                        f"{table.shape[0]}x{table.shape[1]} texels, exactly as the JAX model's prepare")
            kmax = float(o["kappa_max"])
            out.append(Lut(f"{tn}_table", f"{tn}.table", np.transpose(table, (1, 0, 2)).copy(),
                           Axis("n_dot_l", "cosine", -1.0, 1.0), Axis("curvature", "1/mm", 0.0, kmax),
                           "pre-integrated diffuse D(n.l, kappa), albedo folded in (radiance = D/pi * E), unitless",
                           source, note))
    return out


def lut_by_param(luts: list[Lut], param: str) -> Lut:
    for lut in luts:
        if lut.param == param:
            return lut
    raise KeyError(param)
