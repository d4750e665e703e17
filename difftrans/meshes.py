"""Triangle meshes for translucent objects: procedural shapes, file loading, UV atlases.

Conventions: vertex positions in millimetres (world space), faces as int32 vertex triples with
counter-clockwise winding seen from outside, unit vertex normals, UVs in [0, 1]² with v up
(texel row 0 is v = 0; the UV rasteriser flips nothing). Every mesh handed to the renderer has
a UV atlas: loaded meshes keep theirs when they have one, otherwise xatlas makes a unique one.

Built-in shapes (parameters in millimetres):

* ``sphere`` (radius), ``bumpy_sphere`` (radius, amplitude, frequency: smooth radial displacement
  with concave dimples), ``torus`` (major_radius, minor_radius: the hole defeats depth-map
  thickness), ``slab`` (width, height, thickness_min, thickness_max: a thin ear-like lens whose
  thickness grows along x), ``box`` (size: flat faces, hard edges), ``capsule`` (radius, length).
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field

import numpy as np
import trimesh

__all__ = ["MeshData", "BUILTIN_SHAPES", "builtin", "load_mesh_file", "make_mesh", "uv_atlas"]


@dataclass(frozen=True, eq=False)
class MeshData:
    """A render-ready triangle mesh (arrays are read-only NumPy).

    Attributes:
        vertices: [V, 3] float64 positions, mm.
        faces: [F, 3] int32 vertex indices.
        normals: [V, 3] float64 unit shading normals.
        uvs: [V, 2] float64 atlas coordinates in [0, 1]².
        chart_ids: [F] int32 UV chart of each face.
        watertight: whether the surface (vertices merged by position) is closed and manifold.
        texels_per_mm: the atlas's texel density at ``atlas_resolution`` texels (xatlas's figure),
            or None when the UVs came from the file.
        atlas_resolution: the side, in texels, of the square the atlas was packed for.
        source: a short description ("builtin:sphere", a file path).
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    chart_ids: np.ndarray
    watertight: bool
    source: str
    texels_per_mm: float | None = None
    atlas_resolution: int = 512
    flat: bool = False
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("vertices", "faces", "normals", "uvs", "chart_ids"):
            arr = np.ascontiguousarray(getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def bounds(self) -> np.ndarray:
        """[2, 3] axis-aligned bounding box, mm."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)])

    @property
    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        """(centre [3] mm, radius mm) of a sphere enclosing every vertex."""
        c = self.bounds.mean(0)
        return c, float(np.linalg.norm(self.vertices - c, axis=1).max())

    def hash(self) -> str:
        """Content hash of everything that changes a render or a pass."""
        h = hashlib.sha256()
        for arr in (self.vertices, self.faces, self.normals, self.uvs, self.chart_ids):
            h.update(np.ascontiguousarray(arr).tobytes())
        h.update(str(self.flat).encode())
        return h.hexdigest()[:20]

    def trimesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices, self.faces, vertex_normals=self.normals, process=False)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point [N, 3] (mm) lies inside the closed surface.

        Generalised winding number > ½ (the triangles' signed solid angles, Van Oosterom &
        Strackee 1983, summed over 4π): exact for a closed, outward-wound surface, robust on edges
        and vertices, and NumPy only (trimesh's ``contains`` needs the optional ``rtree``).
        """
        pts = np.asarray(points, float).reshape(-1, 3)
        tri = self.vertices[self.faces]  # [F, 3, 3]
        out = np.zeros(len(pts), bool)
        lo, hi = self.bounds
        todo = np.nonzero(np.all((pts >= lo) & (pts <= hi), axis=1))[0]  # outside the box: outside
        chunk = max(1, 500_000 // max(len(tri), 1))
        for s in range(0, len(todo), chunk):
            idx = todo[s:s + chunk]
            r = tri[None] - pts[idx, None, None, :]  # [n, F, 3, 3]
            a, b, c = r[..., 0, :], r[..., 1, :], r[..., 2, :]
            la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
            det = np.einsum("...i,...i->...", a, np.cross(b, c))
            den = (la * lb * lc + np.einsum("...i,...i->...", a, b) * lc
                   + np.einsum("...i,...i->...", a, c) * lb + np.einsum("...i,...i->...", b, c) * la)
            w = (2.0 * np.arctan2(det, den)).sum(1) / (4.0 * np.pi)
            out[idx] = w > 0.5
        return out


# ---------------------------------------------------------------------------------------------
# Procedural shapes (unit construction, then scaled to millimetres)
# ---------------------------------------------------------------------------------------------


def _sphere(radius: float = 10.0, subdivisions: int = 4) -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)


def _bumpy_sphere(radius: float = 10.0, amplitude: float = 0.18, frequency: int = 3,
                  subdivisions: int = 5) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    d = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    f = float(frequency)
    # A smooth band-limited displacement; its negative lobes are concave dimples.
    bump = np.sin(f * np.pi * d[:, 0]) * np.sin(f * np.pi * d[:, 1]) * np.cos(f * np.pi * d[:, 2])
    r = radius * (1.0 + amplitude * bump)
    return trimesh.Trimesh(d * r[:, None], m.faces, process=False)


def _torus(major_radius: float = 10.0, minor_radius: float = 4.0, sections: int = 64,
           tube_sections: int = 32) -> trimesh.Trimesh:
    return trimesh.creation.torus(major_radius=major_radius, minor_radius=minor_radius,
                                  major_sections=sections, minor_sections=tube_sections)


def _slab(width: float = 40.0, height: float = 30.0, thickness_min: float = 1.0,
          thickness_max: float = 6.0, subdivisions: int = 5) -> trimesh.Trimesh:
    """A thin lens in the xy plane, thickness (along z) thickness(x) · sqrt(1 − (2x/W)² − (2y/H)²)
    with thickness(x) growing linearly from ``thickness_min`` at x = −W/2 to ``thickness_max``."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = m.vertices.copy()
    t = thickness_min + (thickness_max - thickness_min) * (v[:, 0] + 1.0) / 2.0
    out = np.stack([v[:, 0] * width / 2, v[:, 1] * height / 2, v[:, 2] * t / 2], axis=1)
    return trimesh.Trimesh(out, m.faces, process=False)


def slab_thickness(x, y, width=40.0, height=30.0, thickness_min=1.0, thickness_max=6.0):
    """Analytic z-thickness (mm) of :func:`_slab` at (x, y) mm (0 outside)."""
    u, w = 2 * np.asarray(x) / width, 2 * np.asarray(y) / height
    t = thickness_min + (thickness_max - thickness_min) * (u + 1.0) / 2.0
    return t * np.sqrt(np.clip(1.0 - u**2 - w**2, 0.0, None))


def _box(size=(20.0, 20.0, 20.0), segments: int = 8) -> trimesh.Trimesh:
    """A box with flat faces: each face is its own grid (edge vertices duplicated) so vertex
    normals stay the face normal, as a game asset with hard edges has them."""
    sx, sy, sz = (np.broadcast_to(np.asarray(size, float), (3,)) / 2.0)
    verts, faces = [], []
    g = np.linspace(-1.0, 1.0, segments + 1)
    uu, vv = np.meshgrid(g, g, indexing="xy")
    quad = []
    n = segments + 1
    for j in range(segments):
        for i in range(segments):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i
            quad += [(a, b, c), (a, c, d)]
    quad = np.asarray(quad)
    for axis in range(3):
        for sign in (-1.0, 1.0):
            p = np.zeros((uu.size, 3))
            u_ax, v_ax = [(1, 2), (2, 0), (0, 1)][axis]
            p[:, axis] = sign
            p[:, u_ax] = uu.ravel()
            p[:, v_ax] = vv.ravel()
            f = quad if sign > 0 else quad[:, ::-1]
            faces.append(f + sum(len(x) for x in verts))
            verts.append(p * np.array([sx, sy, sz]))
    return trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)


def _capsule(radius: float = 6.0, length: float = 16.0, count=(48, 48)) -> trimesh.Trimesh:
    """Capsule along the y axis (``length`` between the hemisphere centres)."""
    m = trimesh.creation.capsule(height=length, radius=radius, count=list(count))
    v = m.vertices
    return trimesh.Trimesh(np.stack([v[:, 0], v[:, 2], -v[:, 1]], 1), m.faces, process=False)


BUILTIN_SHAPES = {
    "sphere": (_sphere, "icosphere; radius (mm)"),
    "bumpy_sphere": (_bumpy_sphere, "sphere with smooth bumps and concave dimples; radius, amplitude, frequency"),
    "torus": (_torus, "torus, a hole; major_radius, minor_radius (mm)"),
    "slab": (_slab, "thin ear-like lens of varying thickness; width, height, thickness_min, thickness_max (mm)"),
    "box": (_box, "box with flat faces and hard edges; size (mm)"),
    "capsule": (_capsule, "capsule along y; radius, length (mm)"),
}


def builtin(shape: str, **params) -> trimesh.Trimesh:
    """A built-in shape as a trimesh (mm). Raises ValueError naming the bad field."""
    if shape not in BUILTIN_SHAPES:
        raise ValueError(f"mesh.shape: unknown built-in {shape!r}; choose one of "
                         f"{', '.join(BUILTIN_SHAPES)} or give mesh.path.")
    fn = BUILTIN_SHAPES[shape][0]
    try:
        mesh = fn(**params)
    except TypeError as exc:
        raise ValueError(f"mesh: bad parameter for shape {shape!r}: {exc}") from None
    return mesh


def load_mesh_file(path: str) -> trimesh.Trimesh:
    """Load an OBJ/PLY/GLB/GLTF/STL file as one triangle mesh (scenes are concatenated).

    Raises:
        FileNotFoundError / ValueError naming ``mesh.path``.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"mesh.path: no such file {path!r}.")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise ValueError(f"mesh.path: could not read {path!r} as a mesh: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"mesh.path: {path!r} has no triangle faces.")
    return loaded


def _file_uvs(mesh: trimesh.Trimesh) -> np.ndarray | None:
    uv = getattr(getattr(mesh, "visual", None), "uv", None)
    if uv is None or len(uv) != len(mesh.vertices):
        return None
    uv = np.asarray(uv, float)
    if not np.all(np.isfinite(uv)):
        return None
    return uv


def _face_charts(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Connected components of faces sharing a (UV-split) vertex: the UV charts."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    f = faces.reshape(-1)
    rows = np.repeat(np.arange(len(faces)), 3)
    inc = sp.csr_matrix((np.ones_like(f), (rows, f)), shape=(len(faces), n_vertices))
    adj = inc @ inc.T
    _, labels = connected_components(adj, directed=False)
    return labels.astype(np.int32)


def uv_atlas(vertices: np.ndarray, faces: np.ndarray, *, resolution: int = 512,
             padding: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """A unique UV atlas from xatlas, packed for a ``resolution``² texture.

    Returns:
        (vmapping [V'] indices into the input vertices, faces [F, 3] over the split vertices,
        uvs [V', 2] in [0, 1]² (isotropic: both axes divided by the atlas's larger side),
        chart ids [F], texels per mm at ``resolution``).
    """
    from .cache import ArrayCache, make_key

    v32 = np.ascontiguousarray(vertices, np.float32)
    f32 = np.ascontiguousarray(faces, np.uint32)
    digest = hashlib.sha256(v32.tobytes() + f32.tobytes()).hexdigest()
    cache = ArrayCache("atlas")
    key = make_key(kind="xatlas", mesh=digest, resolution=int(resolution), padding=int(padding))
    hit = cache.get(key)
    if hit is not None:
        return (hit["vmap"], hit["faces"], hit["uvs"], hit["charts"], float(hit["tpu"]))
    out = _xatlas(v32, f32, resolution, padding)
    cache.put(key, dict(zip(("vmap", "faces", "uvs", "charts", "tpu"), out, strict=True)))
    return out


def _xatlas(vertices, faces, resolution, padding):
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(vertices, faces)
    pack = xatlas.PackOptions()
    pack.resolution = int(resolution)
    pack.padding = int(padding)
    pack.bilinear = True
    atlas.generate(xatlas.ChartOptions(), pack)
    vmap, new_faces, uv = atlas[0]
    w, h = atlas.width, atlas.height
    side = float(max(w, h))
    uv_px = uv * np.array([w, h], float)
    uv_n = uv_px / side
    charts = np.full(len(new_faces), -1, np.int32)
    for c in range(atlas.get_mesh_chart_count(0)):
        charts[np.asarray(atlas.get_mesh_chart(0, c).faces, np.int64)] = c
    if np.any(charts < 0):  # faces xatlas left out of every chart: use connectivity
        charts = _face_charts(new_faces, len(vmap))
    # xatlas packs at texels_per_unit into a side×side square; rescale to `resolution`.
    tpu = float(atlas.texels_per_unit) * resolution / side
    return (vmap.astype(np.int64), new_faces.astype(np.int32), uv_n, charts, tpu)


def _spherical_uv(vertices: np.ndarray, faces: np.ndarray):
    """Latitude-longitude UVs with a seam at φ = ±π (vertices split along it): strong stretch at
    the poles, the classic case for texture-space diffusion's stretch correction."""
    c = vertices.mean(0)
    d = vertices - c
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    phi = np.arctan2(d[:, 1], d[:, 0])
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    u = (phi + np.pi) / (2 * np.pi)
    v = 1.0 - theta / np.pi
    uv = np.stack([u, v], 1)
    # a vertex on the polar axis has no longitude: it is split per face and takes the mean u of
    # the face's other vertices (else its arbitrary u stretches, even flips, the polar triangles)
    pole = np.hypot(d[:, 0], d[:, 1]) < 1e-9
    # split faces that straddle the seam: move their small-u vertices to u + 1 copies
    fu = np.where(pole[faces], np.nan, u[faces])
    with np.errstate(invalid="ignore"):
        wrap = (np.nanmax(fu, 1) - np.nanmin(fu, 1)) > 0.5
    new_verts = list(range(len(vertices)))
    new_uv = [*uv]
    faces = faces.copy()
    extra: dict[int, int] = {}
    for fi in np.nonzero(wrap | pole[faces].any(1))[0]:
        for k in range(3):
            vi = faces[fi, k]
            if wrap[fi] and not pole[vi] and u[vi] < 0.5:
                if vi not in extra:
                    extra[vi] = len(new_verts)
                    new_verts.append(vi)
                    new_uv.append(np.array([u[vi] + 1.0, v[vi]]))
                faces[fi, k] = extra[vi]
        for k in range(3):
            vi = faces[fi, k]
            if vi < len(vertices) and pole[vi]:
                others = [new_uv[faces[fi, j]][0] for j in range(3) if j != k]
                faces[fi, k] = len(new_verts)
                new_verts.append(vi)
                new_uv.append(np.array([float(np.mean(others)), v[vi]]))
    uv = np.asarray(new_uv)
    uv[:, 0] /= uv[:, 0].max()
    vmap = np.asarray(new_verts)
    return vmap, faces.astype(np.int32), uv, np.zeros(len(faces), np.int32)


def make_mesh(tm: trimesh.Trimesh, *, source: str, scale: float = 1.0,
              translate=(0.0, 0.0, 0.0), uv_mode: str = "auto", atlas_resolution: int = 512,
              flat: bool = False) -> MeshData:
    """Turn a trimesh (in its own units) into a render-ready :class:`MeshData` in millimetres.

    Args:
        tm: the input mesh.
        source: description for reports.
        scale: millimetres per mesh unit (> 0).
        translate: [3] offset in mm, applied after scaling.
        uv_mode: ``auto`` (the file's UVs, else xatlas), ``xatlas``, ``spherical`` or ``file``.
        atlas_resolution: texture side (texels) xatlas packs for.
        flat: use face normals (hard edges); ``box`` does this by construction.

    Raises:
        ValueError: no faces, non-finite vertices, or ``uv_mode = "file"`` on a mesh without UVs.
    """
    if len(tm.faces) == 0:
        raise ValueError(f"mesh: {source} has no faces.")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"mesh.scale: millimetres per unit must be > 0, got {scale!r}.")
    verts = np.asarray(tm.vertices, float) * scale + np.asarray(translate, float)
    faces = np.asarray(tm.faces, np.int64)
    if not np.all(np.isfinite(verts)):
        raise ValueError(f"mesh: {source} has non-finite vertex positions.")

    merged = trimesh.Trimesh(verts, faces, process=False)
    merged.merge_vertices()
    watertight = bool(merged.is_watertight and merged.is_winding_consistent)
    if watertight and merged.volume < 0:  # inside-out: flip so normals point outward
        faces = faces[:, ::-1]
        merged.invert()

    # smooth normals: computed on the merged (welded) mesh so UV splits do not crease shading
    if flat:
        normals_src = None
    else:
        weld = trimesh.Trimesh(verts, faces, process=False)
        weld.merge_vertices()
        # map original vertex -> welded vertex by position
        _, inverse = np.unique(np.round(verts, 9), axis=0, return_inverse=True)
        welded_normals = np.zeros((inverse.max() + 1, 3))
        fn = np.cross(verts[faces[:, 1]] - verts[faces[:, 0]], verts[faces[:, 2]] - verts[faces[:, 0]])
        for k in range(3):
            np.add.at(welded_normals, inverse.reshape(-1)[faces[:, k]], fn)
        normals_src = welded_normals[inverse.reshape(-1)]
        normals_src /= np.maximum(np.linalg.norm(normals_src, axis=1, keepdims=True), 1e-20)

    file_uv = _file_uvs(tm)
    if uv_mode not in ("auto", "xatlas", "spherical", "file"):
        raise ValueError(f"mesh.uv: unknown mode {uv_mode!r}; use auto, xatlas, spherical or file.")
    if uv_mode == "file" and file_uv is None:
        raise ValueError(f"mesh.uv = 'file' but {source} has no per-vertex UVs.")
    tpm = None
    if uv_mode in ("file", "auto") and file_uv is not None:
        vmap = np.arange(len(verts))
        new_faces = faces.astype(np.int32)
        uvs = np.clip(file_uv, 0.0, 1.0)
        charts = _face_charts(new_faces, len(verts))
    elif uv_mode == "spherical":
        vmap, new_faces, uvs, charts = _spherical_uv(verts, faces)
    else:
        vmap, new_faces, uvs, charts, tpm = uv_atlas(verts, faces, resolution=atlas_resolution)

    v_out = verts[vmap]
    if flat:
        # per-face normals need per-face vertices: split every face
        tri = v_out[new_faces]
        fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-20)
        idx = new_faces.reshape(-1)
        v_out = v_out[idx]
        uvs = uvs[idx]
        n_out = np.repeat(fn, 3, axis=0)
        new_faces = np.arange(len(idx), dtype=np.int32).reshape(-1, 3)
    else:
        n_out = normals_src[vmap]
    return MeshData(vertices=v_out, faces=new_faces, normals=n_out, uvs=uvs,
                    chart_ids=charts, watertight=watertight, source=source,
                    texels_per_mm=tpm, atlas_resolution=atlas_resolution, flat=flat)
