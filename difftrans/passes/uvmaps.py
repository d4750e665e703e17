"""Texture-space (UV) maps of a mesh's atlas, by vectorised NumPy rasterisation.

For texture-space diffusion the irradiance is evaluated per texel, so every texel needs the surface
point it stands for. Texel (i, j) of an N×N map has its centre at uv = ((j + ½)/N, (i + ½)/N) and is
covered when that centre lies inside a triangle of the atlas (the GPU's rasterisation rule, up to
ties on shared edges). Gutter texels (outside every chart) get the index of the nearest covered
texel (:func:`scipy.ndimage.distance_transform_edt`), the dilation that keeps blurs from pulling
black in from outside a chart.

Conventions: lengths in mm, texel densities in texels per mm, NumPy arrays out.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..errors import FieldError
from ..meshes import MeshData
from .gbuffer import vertex_curvature

__all__ = ["uv_maps", "rasterize_uv", "face_texel_density", "chart_groups"]


def face_texel_density(mesh: MeshData, resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-face texel density at ``resolution``: (isotropic texels/mm [F], along (u, v) [F, 2]).

    Isotropic density = √(texel area / surface area); along u (v) it is 1 / |∂p/∂u| with u in texels,
    from the UV Jacobian J = E D⁻¹ (E: world edge vectors, D: texel edge vectors).
    """
    p = mesh.vertices[mesh.faces]
    t = mesh.uvs[mesh.faces] * resolution
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=2)  # [F, 3, 2]
    d = np.stack([t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]], axis=2)  # [F, 2, 2]
    area_w = 0.5 * np.linalg.norm(np.cross(e[..., 0], e[..., 1]), axis=1)
    det = d[:, 0, 0] * d[:, 1, 1] - d[:, 0, 1] * d[:, 1, 0]
    area_t = 0.5 * np.abs(det)
    iso = np.sqrt(area_t / np.maximum(area_w, 1e-20))
    safe = np.where(np.abs(det) > 1e-20, det, 1.0)
    dinv = np.stack([np.stack([d[:, 1, 1], -d[:, 0, 1]], -1),
                     np.stack([-d[:, 1, 0], d[:, 0, 0]], -1)], 1) / safe[:, None, None]
    jac = e @ dinv  # [F, 3, 2]: mm per texel along u and v
    along = 1.0 / np.maximum(np.linalg.norm(jac, axis=1), 1e-20)
    bad = np.abs(det) <= 1e-20
    iso[bad] = 0.0
    along[bad] = 0.0
    return iso, along


def rasterize_uv(mesh: MeshData, resolution: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Which face covers each texel centre, and where.

    Returns:
        (face [N, N] int64, −1 where uncovered; barycentrics (b1, b2) [N, N, 2]; covered [N, N] bool).
    """
    n = int(resolution)
    xy = mesh.uvs * n - 0.5  # continuous texel coordinates of the vertices
    tri = xy[mesh.faces]  # [F, 3, 2]
    lo = np.clip(np.ceil(tri.min(1) - 1e-9), 0, n - 1).astype(np.int64)
    hi = np.clip(np.floor(tri.max(1) + 1e-9), 0, n - 1).astype(np.int64)
    span = np.maximum(hi - lo + 1, 0)
    span[(tri.max(1) < 0).any(1) | (tri.min(1) > n - 1).any(1)] = 0
    count = span[:, 0] * span[:, 1]
    face_of = np.repeat(np.arange(len(tri)), count)
    start = np.repeat(np.cumsum(count) - count, count)
    local = np.arange(count.sum()) - start
    ix = lo[face_of, 0] + local % np.maximum(span[face_of, 0], 1)
    iy = lo[face_of, 1] + local // np.maximum(span[face_of, 0], 1)
    a, b, c = tri[face_of, 0], tri[face_of, 1], tri[face_of, 2]
    px, py = ix.astype(float), iy.astype(float)
    v0 = b - a
    v1 = c - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-14
    den = np.where(ok, den, 1.0)
    wx, wy = px - a[:, 0], py - a[:, 1]
    b1 = (wx * v1[:, 1] - v1[:, 0] * wy) / den
    b2 = (v0[:, 0] * wy - wx * v0[:, 1]) / den
    inside = ok & (b1 >= -1e-9) & (b2 >= -1e-9) & (b1 + b2 <= 1 + 1e-9)
    face = np.full((n, n), -1, np.int64)
    bary = np.zeros((n, n, 2))
    face[iy[inside], ix[inside]] = face_of[inside]
    bary[iy[inside], ix[inside]] = np.stack([b1[inside], b2[inside]], 1)
    return face, bary, face >= 0


def chart_groups(chart: np.ndarray, margin: int) -> np.ndarray:
    """Partition the charts into groups whose members lie more than ``margin`` texels apart
    (greedy colouring of the graph "bounding boxes grown by margin overlap"), as [G, N, N]
    float32 masks. Blurring one group at a time never mixes two charts that are neighbours in the
    atlas but not on the surface (texture-space diffusion's ``edge = "chart"``)."""
    ids = [int(c) for c in np.unique(chart) if c >= 0]
    boxes = {}
    for c in ids:
        rows, cols = np.nonzero(chart == c)
        boxes[c] = (rows.min() - margin, rows.max() + margin, cols.min() - margin, cols.max() + margin)

    def near(a, b):
        ra, rb = boxes[a], boxes[b]
        return not (ra[1] < rb[0] or rb[1] < ra[0] or ra[3] < rb[2] or rb[3] < ra[2])

    order = sorted(ids, key=lambda c: -int((chart == c).sum()))
    colour: dict[int, int] = {}
    for c in order:
        used = {colour[d] for d in colour if near(c, d)}
        colour[c] = next(g for g in range(len(ids) + 1) if g not in used)
    n_groups = max(colour.values()) + 1 if colour else 1
    groups = np.zeros((n_groups,) + chart.shape, np.float32)
    for c, g in colour.items():
        groups[g][chart == c] = 1.0
    return groups


def uv_maps(mesh: MeshData, resolution: int = 256, curvature: bool = False) -> dict[str, np.ndarray]:
    """The arrays of a :class:`~difftrans.render.buffers.UVMaps` at ``resolution``² texels.

    Raises:
        ValueError: resolution outside 8..4096, or the atlas covers no texel.
    """
    if not isinstance(resolution, int | np.integer) or not 8 <= resolution <= 4096:
        raise FieldError("uv_resolution", f"texels per side must be 8..4096, got {resolution!r}.")
    n = int(resolution)
    face, bary, covered = rasterize_uv(mesh, n)
    if not covered.any():
        raise FieldError("uv", "the mesh's UV atlas covers no texel; check mesh.uv.")
    f = np.where(covered, face, 0).reshape(-1)
    b = bary.reshape(-1, 2)
    tri = mesh.faces[f]
    w0 = (1 - b[:, 0] - b[:, 1])[:, None]
    w1, w2 = b[:, :1], b[:, 1:]

    def interp(attr):
        a = attr[tri]
        return w0 * a[:, 0] + w1 * a[:, 1] + w2 * a[:, 2] if a.ndim == 3 else (
            w0[:, 0] * a[:, 0] + w1[:, 0] * a[:, 1] + w2[:, 0] * a[:, 2])

    pos = interp(mesh.vertices)
    nor = interp(mesh.normals)
    nor /= np.maximum(np.linalg.norm(nor, axis=1, keepdims=True), 1e-20)
    iso, along = face_texel_density(mesh, n)
    _, (ri, ci) = ndimage.distance_transform_edt(~covered, return_distances=True, return_indices=True)
    dil = (ri * n + ci).reshape(-1)
    out = {
        "mask": covered.astype(np.float32),
        "position": pos[dil].reshape(n, n, 3),
        "normal": nor[dil].reshape(n, n, 3),
        "chart": np.where(covered, mesh.chart_ids[np.where(covered, face, 0)], -1).astype(np.int32),
        "dilate": dil.reshape(n, n).astype(np.int32),
        "texels_per_mm": iso[f][dil].reshape(n, n),
        "stretch": along[f][dil].reshape(n, n, 2),
    }
    # the atlas's reference density (median over chart texels) and the 2–98 % range of
    # density / reference, for texture-space diffusion's widths and stretch correction
    inside_tpm = iso[f][covered.reshape(-1)]
    ref = float(np.median(inside_tpm))
    out["texel_ref"] = np.asarray(ref)
    out["density_range"] = np.quantile(inside_tpm / ref, [0.02, 0.98])
    out["groups"] = chart_groups(out["chart"], max(4, n // 6))
    if curvature:
        out["curvature"] = interp(vertex_curvature(mesh))[dil].reshape(n, n)
    return {k: (v.astype(np.float32) if v.dtype.kind == "f" else v) for k, v in out.items()}
