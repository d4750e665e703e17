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
  Every parameter has a type and a range (:data:`SHAPE_PARAMS`); whole numbers are never rounded.

Limits (checked before any heavy work, so a bad size fails in milliseconds with the estimate and
the limit rather than after minutes or an out-of-memory kill):

* :data:`MAX_FACES` faces for any mesh (built-in or file), estimated at :data:`BYTES_PER_FACE`
  while building; :data:`MAX_ATLAS_FACES` for a mesh xatlas has to unwrap (its run time grows
  faster than linearly: ~17–30 s at 80 000 faces on these machines).
* ``atlas_resolution`` in :data:`ATLAS_RESOLUTION` texels per side.
* bounding radius (after ``mesh.scale``) in [:data:`MIN_RADIUS_MM`, :data:`MAX_RADIUS_MM`] and a
  non-zero surface area (no all-collinear or all-coincident "meshes").
* mesh files: :data:`MESH_FORMATS`, at most :data:`MAX_FILE_BYTES` bytes.
"""

from __future__ import annotations

import hashlib
import inspect
import math
import numbers
import os
import re
from dataclasses import dataclass, field

import numpy as np
import trimesh

from .errors import FieldError, InputError

__all__ = ["MeshData", "BUILTIN_SHAPES", "SHAPE_PARAMS", "builtin", "check_shape_params",
           "estimate_faces", "load_mesh_file", "make_mesh", "uv_atlas",
           "MAX_FACES", "MAX_ATLAS_FACES", "BYTES_PER_FACE", "ATLAS_RESOLUTION", "MIN_RADIUS_MM",
           "MAX_RADIUS_MM", "MAX_FILE_BYTES", "MESH_FORMATS"]

# ---- limits (the README's "Limits" section lists them with these reasons) -------------------
#: faces of any mesh: ~0.5 GiB while building at BYTES_PER_FACE; a 4096² render of a sphere
#: tessellated to 20 480 faces already has sub-pixel silhouette error (0.6 px at most).
MAX_FACES = 500_000
#: faces of a mesh whose atlas xatlas generates (measured: 1.7 s at 20 000 faces, 17–30 s at
#: 80 000): above it, give the file its own UVs (uv = "file") or use uv = "spherical".
MAX_ATLAS_FACES = 100_000
#: peak memory per face while building a MeshData (weld, normals, atlas), measured 0.7–1.1 KB.
BYTES_PER_FACE = 1024
#: atlas_resolution range: below 16 texels the 6-texel padding leaves no room for charts; above
#: 8192 xatlas's packing bitmaps and time grow with the square (4.5 s at 8192, ~1 byte per
#: texel) while the texture-space maps it serves are at most 4096² (uv_resolution).
ATLAS_RESOLUTION = (16, 8192)
XATLAS_BYTES_PER_TEXEL = 1
#: bounding radius after mesh.scale, mm: below 1 µm the object is about one wavelength of visible
#: light (radiative transfer no longer describes it) and xatlas drops its faces as degenerate;
#: above 1 km positions lose float32 precision at millimetre scale.
MIN_RADIUS_MM = 1e-3
MAX_RADIUS_MM = 1e6
#: mesh files: formats trimesh reads here, and a size cap checked before reading.
MESH_FORMATS = ("obj", "ply", "stl", "off", "glb", "gltf")
MAX_FILE_BYTES = 512 * 2**20
_TEXT_FORMATS = ("obj", "off", "gltf")  # read as UTF-8 text (else trimesh guesses an encoding)
#: whole-number ranges of the built-in shapes' tessellation parameters
MAX_SUBDIVISIONS = 5  # icosphere: 20·4ⁿ faces; n = 6 (81 920 faces) crashes xatlas 0.0.11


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


@dataclass(frozen=True)
class _Param:
    """A built-in shape parameter: ``kind`` is ``length`` (mm, > 0), ``real``, ``int`` (a whole
    number, never rounded), ``lengths`` (one length or three) or ``ints2`` (two whole numbers)."""

    kind: str
    lo: float | None = None
    hi: float | None = None
    hi_open: bool = False
    lo_open: bool = False
    doc: str = ""


_LEN = _Param("length", 0.0, MAX_RADIUS_MM, lo_open=True, doc="mm")
_SUB = _Param("int", 0, MAX_SUBDIVISIONS,
              doc=f"an icosphere has 20·4ⁿ faces; {MAX_SUBDIVISIONS} gives {20 * 4**MAX_SUBDIVISIONS:,} and "
                  "at most 0.6 px silhouette error even filling a 4096² image; 6 crashes xatlas")

#: shape -> parameter -> type and range (defaults are the shape functions' own).
SHAPE_PARAMS: dict[str, dict[str, _Param]] = {
    "sphere": {"radius": _LEN, "subdivisions": _SUB},
    "bumpy_sphere": {"radius": _LEN, "amplitude": _Param("real", 0.0, 1.0, hi_open=True,
                                                         doc="relative bump height"),
                     # 20 half-periods across: ~4 edges per bump at 5 subdivisions
                     "frequency": _Param("real", 0.0, 20.0, lo_open=True, doc="bumps per diameter"),
                     "subdivisions": _SUB},
    "torus": {"major_radius": _LEN, "minor_radius": _LEN,
              "sections": _Param("int", 3, 1024, doc="2·sections·tube_sections faces"),
              "tube_sections": _Param("int", 3, 512, doc="2·sections·tube_sections faces")},
    "slab": {"width": _LEN, "height": _LEN, "thickness_min": _LEN, "thickness_max": _LEN,
             "subdivisions": _SUB},
    "box": {"size": _Param("lengths", 0.0, MAX_RADIUS_MM, lo_open=True, doc="mm"),
            "segments": _Param("int", 1, 128, doc="12·segments² faces")},
    "capsule": {"radius": _LEN, "length": _Param("real", 0.0, MAX_RADIUS_MM, doc="mm"),
                "count": _Param("ints2", 3, 256, doc="about 2·around·along faces")},
}


def _is_whole(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool | np.bool_)


def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)


def _range_text(p: _Param) -> str:
    lo = f"{'>' if p.lo_open else '>='} {p.lo:g}" if p.lo is not None else ""
    hi = f"{'<' if p.hi_open else '<='} {p.hi:g}" if p.hi is not None else ""
    return " and ".join(x for x in (lo, hi) if x)


def _check_scalar(path: str, v, p: _Param, whole: bool):
    if whole:
        if _is_real(v) and not _is_whole(v) and math.isfinite(v):
            near = f"{math.floor(v)} or {math.ceil(v)}" if v != int(v) else f"{int(v)}"
            raise FieldError(path, f"expected a whole number from {p.lo:g} to {p.hi:g}, got {v!r}; "
                             f"it is not rounded: write {near}.")
        if not _is_whole(v):
            raise FieldError(path, f"expected a whole number from {p.lo:g} to {p.hi:g}, got {v!r}.")
        v = int(v)
    else:
        if not _is_real(v) or not math.isfinite(v):
            raise FieldError(path, f"expected a finite number ({_range_text(p)}), got {v!r}.")
        v = float(v)
    bad = ((p.lo is not None and (v < p.lo or (p.lo_open and v == p.lo)))
           or (p.hi is not None and (v > p.hi or (p.hi_open and v == p.hi))))
    if bad and whole:
        raise FieldError(path, f"expected a whole number from {p.lo:g} to {p.hi:g}"
                         f"{(' (' + p.doc + ')') if p.doc else ''}, got {v!r}.")
    if bad:
        raise FieldError(path, f"must be {_range_text(p)}{(' (' + p.doc + ')') if p.doc else ''}, "
                         f"got {v!r}.")
    return v


def check_shape_params(shape: str, params: dict, field_prefix: str = "mesh") -> dict:
    """Validate a built-in shape's parameters (types, ranges, relations); returns them typed.

    Raises:
        ValueError: naming the field (``mesh.<parameter>``) and the allowed values.
    """
    if shape not in BUILTIN_SHAPES:
        raise FieldError(f"{field_prefix}.shape", f"unknown built-in {shape!r}; choose one of "
                         f"{', '.join(BUILTIN_SHAPES)} or give {field_prefix}.path.")
    spec = SHAPE_PARAMS[shape]
    unknown = sorted(set(params) - set(spec))
    if unknown:
        raise FieldError(field_prefix, f"unknown parameter(s) {', '.join(unknown)} for shape "
                         f"{shape!r}; it takes {', '.join(spec)}.")
    out = {}
    for k, v in params.items():
        p, path = spec[k], f"{field_prefix}.{k}"
        if p.kind in ("length", "real"):
            out[k] = _check_scalar(path, v, p, whole=False)
        elif p.kind == "int":
            if k == "subdivisions" and _is_whole(v) and v > p.hi:
                n = 20 * 4 ** min(int(v), 40)
                raise FieldError(
                    path, f"{v} would build {n:,} faces (about {_gib(n * BYTES_PER_FACE)} at "
                    f"~{BYTES_PER_FACE} bytes per face); the limit is {p.hi} ({20 * 4**p.hi:,} "
                    "faces, at most 0.6 px silhouette error even filling a 4096² image; 6 crashes xatlas): use "
                    f"subdivisions <= {p.hi}.")
            out[k] = _check_scalar(path, v, p, whole=True)
        elif p.kind == "lengths":
            if not isinstance(v, list | tuple | np.ndarray):
                out[k] = _check_scalar(path, v, p, whole=False)
                continue
            if len(v) not in (1, 3):
                raise FieldError(path, f"expected one length or three [x, y, z] (mm), got {v!r}.")
            out[k] = tuple(_check_scalar(path, x, p, whole=False) for x in v)
        elif p.kind == "ints2":
            if not isinstance(v, list | tuple) or len(v) != 2:
                raise FieldError(path, f"expected two whole numbers [around, along], got {v!r}.")
            out[k] = tuple(_check_scalar(path, x, p, whole=True) for x in v)
    if shape == "torus":
        d = _defaults(shape) | out
        if d["minor_radius"] >= d["major_radius"]:
            raise FieldError(f"{field_prefix}.minor_radius", "must be smaller than major_radius "
                             f"({d['major_radius']:g} mm) or the tube intersects itself, got "
                             f"{d['minor_radius']:g}.")
    return out


def _defaults(shape: str) -> dict:
    sig = inspect.signature(BUILTIN_SHAPES[shape][0])
    return {k: p.default for k, p in sig.parameters.items()}


def estimate_faces(shape: str, params: dict) -> int:
    """Triangle count a built-in shape will have (closed form, before building it)."""
    d = _defaults(shape) | dict(params)
    if shape in ("sphere", "bumpy_sphere", "slab"):
        return 20 * 4 ** int(d["subdivisions"])
    if shape == "torus":
        return 2 * int(d["sections"]) * int(d["tube_sections"])
    if shape == "box":
        return 12 * int(d["segments"]) ** 2
    if shape == "capsule":
        a, b = (int(x) for x in d["count"])
        return 2 * (a + a % 2) * (b + b % 2)
    raise FieldError("mesh.shape", f"unknown built-in {shape!r}.")


def _gib(n_bytes: float) -> str:
    if n_bytes >= 2**30:
        return f"{n_bytes / 2**30:,.1f} GiB"
    return f"{n_bytes / 2**20:,.0f} MiB"


def _faces_message(what: str, n_faces: int, fix: str) -> str:
    return (f"{what} {n_faces:,} faces (about {_gib(n_faces * BYTES_PER_FACE)} while building, at "
            f"~{BYTES_PER_FACE} bytes per face); the limit is {MAX_FACES:,} faces "
            f"({_gib(MAX_FACES * BYTES_PER_FACE)}): {fix}.")


def builtin(shape: str, **params) -> trimesh.Trimesh:
    """A built-in shape as a trimesh (mm). Raises ValueError naming the bad field.

    The parameters are validated (:func:`check_shape_params`) and the face count estimated
    (:func:`estimate_faces`) before anything is allocated."""
    params = check_shape_params(shape, params)
    n = estimate_faces(shape, params)
    if n > MAX_FACES:
        tess = [k for k, p in SHAPE_PARAMS[shape].items() if p.kind in ("int", "ints2")]
        raise FieldError(f"mesh.{', mesh.'.join(tess)}",
                         _faces_message(f"{shape} would have", n, f"lower {' or '.join(tess)}"))
    fn = BUILTIN_SHAPES[shape][0]
    try:
        mesh = fn(**params)
    except TypeError as exc:
        raise FieldError("mesh", f"bad parameter for shape {shape!r}: {exc}") from None
    return mesh


def _check_atlas_resolution(resolution) -> int:
    lo, hi = ATLAS_RESOLUTION
    if _is_real(resolution) and not _is_whole(resolution):
        raise FieldError("mesh.atlas_resolution", f"expected a whole number of texels from {lo} to "
                         f"{hi}, got {resolution!r}; it is not rounded.")
    if not _is_whole(resolution):
        raise FieldError("mesh.atlas_resolution", f"expected a whole number of texels from {lo} to "
                         f"{hi}, got {resolution!r}.")
    r = int(resolution)
    if r > hi:
        raise FieldError(
            "mesh.atlas_resolution", f"{r}² = {r * r:.3g} texels (about {_gib(r * r * XATLAS_BYTES_PER_TEXEL)} "
            f"of xatlas packing bitmaps, and packing time growing with the square) is above the "
            f"limit {hi} ({_gib(hi * hi * XATLAS_BYTES_PER_TEXEL)}); the texture-space maps are at "
            f"most 4096² (uv_resolution), so use at most {hi} (512 is the default).")
    if r < lo:
        raise FieldError("mesh.atlas_resolution", f"must be >= {lo} texels (the atlas keeps a "
                         f"6-texel padding around each chart), got {r}.")
    return r


def _quick_face_count(path: str, ext: str) -> int | None:
    """A lower bound on the triangle count read from the file without parsing it (PLY header,
    binary STL count, OBJ ``f`` lines), so an oversized file is refused before it is loaded."""
    try:
        with open(path, "rb") as f:
            if ext == "ply":
                head = f.read(64 * 1024)
                m = re.search(rb"^element\s+face\s+(\d+)", head, re.M)
                return int(m.group(1)) if m else None
            if ext == "stl":
                head = f.read(84)
                if len(head) == 84 and not head[:5].lower() == b"solid":
                    n = int.from_bytes(head[80:84], "little")
                    size = os.path.getsize(path)
                    if size != 84 + 50 * n:
                        raise FieldError(
                            "mesh.path", f"{path!r} is not a valid binary STL file: its header counts "
                            f"{n:,} triangles ({84 + 50 * n:,} bytes) but the file has {size:,} "
                            "bytes; export the mesh again.")
                    return n
                return None
            if ext == "obj":
                n, prev = 0, b"\n"
                while chunk := f.read(1 << 24):
                    n += (prev + chunk).count(b"\nf ")
                    prev = chunk[-1:]
                return n
    except OSError:
        return None
    return None


def load_mesh_file(path: str) -> trimesh.Trimesh:
    """Load an OBJ/PLY/GLB/GLTF/STL/OFF file as one triangle mesh (scenes are concatenated).

    The format, the file size (:data:`MAX_FILE_BYTES`) and, where the header tells, the face count
    (:data:`MAX_FACES`) are checked before the file is parsed; OBJ, OFF and GLTF must be UTF-8 text.

    Raises:
        FileNotFoundError / ValueError naming ``mesh.path`` and the fix.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"mesh.path: no such file {path!r}.")
    ext = os.path.splitext(path)[1].lower().lstrip(".")
    if ext not in MESH_FORMATS:
        raise FieldError("mesh.path", f"{path!r} has an unsupported format {('.' + ext) if ext else '(no extension)'}; "
                         f"export it as one of {', '.join('.' + e for e in MESH_FORMATS)}.")
    size = os.path.getsize(path)
    if size > MAX_FILE_BYTES:
        raise FieldError("mesh.path", f"{path!r} is {_gib(size)}, above the {_gib(MAX_FILE_BYTES)} "
                         f"limit for mesh files; decimate it below {MAX_FACES:,} faces (e.g. "
                         "Blender's Decimate modifier) or save it as binary PLY.")
    quick = _quick_face_count(path, ext)
    if quick is not None and quick > MAX_FACES:
        raise FieldError("mesh.path", _faces_message(f"{path!r} has at least", quick,
                                                     "decimate it (e.g. Blender's Decimate modifier, "
                                                     "or trimesh's simplify_quadric_decimation)"))
    if ext in _TEXT_FORMATS:
        with open(path, "rb") as f:
            data = f.read()
        bad = data.find(b"\x00")
        if bad < 0:
            try:
                data.decode("utf-8")
            except UnicodeDecodeError as exc:
                bad = exc.start
        if bad >= 0:
            raise FieldError("mesh.path", f"{path!r} is not a text .{ext} file (byte {data[bad]:#04x} at "
                             f"offset {bad} is not UTF-8 text); check the file, or export the mesh "
                             "again as OBJ or PLY.")
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except ImportError as exc:  # a malformed file sends trimesh down an optional-module path
        raise FieldError("mesh.path", f"could not read {path!r} as a .{ext} mesh: the file is "
                         f"malformed (trimesh looked for the optional module {exc.name!r}); export "
                         "it again as OBJ or PLY.") from exc
    except Exception as exc:  # trimesh raises many types for malformed files
        raise FieldError("mesh.path", f"could not read {path!r} as a mesh: {exc}") from exc
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise FieldError("mesh.path", f"{path!r} has no triangle faces.")
    if len(loaded.faces) > MAX_FACES:
        raise FieldError("mesh.path", _faces_message(f"{path!r} has", len(loaded.faces),
                                                     "decimate it (e.g. Blender's Decimate modifier, "
                                                     "or trimesh's simplify_quadric_decimation)"))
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


def _atlas_faces_message(n: int) -> str:
    return (f"xatlas would have to unwrap {n:,} faces; the limit is {MAX_ATLAS_FACES:,} "
            "(its time grows faster than linearly: ~17-30 s at 80 000 faces): give the file its "
            "own UVs (uv = \"file\"), use uv = \"spherical\", or decimate the mesh.")


def uv_atlas(vertices: np.ndarray, faces: np.ndarray, *, resolution: int = 512,
             padding: int = 6) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
    """A unique UV atlas from xatlas, packed for a ``resolution``² texture.

    Returns:
        (vmapping [V'] indices into the input vertices, faces [F, 3] over the split vertices,
        uvs [V', 2] in [0, 1]² (isotropic: both axes divided by the atlas's larger side),
        chart ids [F], texels per mm at ``resolution``).

    Raises:
        ValueError: ``mesh.atlas_resolution`` outside :data:`ATLAS_RESOLUTION`, more than
            :data:`MAX_ATLAS_FACES` faces (``mesh.uv``), or an atlas xatlas could not build.
    """
    from .cache import ArrayCache, make_key

    resolution = _check_atlas_resolution(resolution)
    if len(faces) > MAX_ATLAS_FACES:
        raise FieldError("mesh.uv", _atlas_faces_message(len(faces)))
    v32 = np.ascontiguousarray(vertices, np.float32)
    f32 = np.ascontiguousarray(faces, np.uint32)
    digest = hashlib.sha256(v32.tobytes() + f32.tobytes()).hexdigest()
    cache = ArrayCache("atlas")
    # xatlas treats faces below ~FLT_EPSILON area (in mesh units) as degenerate: a small but
    # valid mesh is unwrapped at unit size instead (its own cache key; texel density rescaled)
    norm = _xatlas_normalisation(vertices, faces)
    extra = {"normalised": True} if norm is not None else {}
    key = make_key(kind="xatlas", mesh=digest, resolution=int(resolution), padding=int(padding),
                   **extra)
    hit = cache.get(key)
    if hit is not None:
        return (hit["vmap"], hit["faces"], hit["uvs"], hit["charts"], float(hit["tpu"]))
    if norm is not None:
        centre, size = norm
        vn = np.ascontiguousarray((np.asarray(vertices, float) - centre) / size, np.float32)
        vmap, nf, uv, charts, tpu = _xatlas(vn, f32, resolution, padding)
        out = (vmap, nf, uv, charts, tpu / size)
    else:
        out = _xatlas(v32, f32, resolution, padding)
    cache.put(key, dict(zip(("vmap", "faces", "uvs", "charts", "tpu"), out, strict=True)))
    return out


#: median face area (mesh units², mm²) below which xatlas gets the mesh scaled to unit size
_XATLAS_SMALL_FACE_AREA = 1e-4


def _xatlas_normalisation(vertices, faces):
    v = np.asarray(vertices, float)
    tri = v[np.asarray(faces, np.int64)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if len(area) == 0 or np.median(area) >= _XATLAS_SMALL_FACE_AREA:
        return None
    lo, hi = v.min(0), v.max(0)
    size = float(np.max(hi - lo)) / 2.0
    if not size > 0:
        return None
    return (lo + hi) / 2.0, size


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
    if not side > 0 or atlas.get_mesh_chart_count(0) == 0 or not atlas.texels_per_unit > 0:
        raise FieldError("mesh.uv", f"xatlas found no chart to unwrap in {len(faces):,} faces (every "
                         "face is degenerate at its precision); check the mesh (mesh.path, "
                         "mesh.scale) or use uv = \"spherical\".")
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


#: a closed mesh must enclose more than this × area^1.5 (a sphere: 0.094; a 10 × 10 mm plate
#: 0.01 mm thick: 3.5e-4); below, its "interior" is round-off of coplanar or folded faces
MIN_VOLUME_RATIO = 1e-6


def _check_extent(verts: np.ndarray, faces: np.ndarray, source: str, field_: str, scale: float):
    """Refuse a mesh too small, too large or without surface (collinear / coincident vertices)."""
    lo, hi = verts.min(0), verts.max(0)
    radius = float(np.linalg.norm(verts - (lo + hi) / 2.0, axis=1).max())
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    if not (radius > 0 and area > 1e-12 * radius * radius):
        raise FieldError(
            field_, f"{source} has no surface: its {len(faces):,} faces have zero total area "
            "(all vertices on one line or one point); export the actual surface.")
    if radius < MIN_RADIUS_MM:
        raise FieldError(
            "mesh.scale", f"{source} is {radius:.3g} mm in bounding radius (mesh.scale = {scale:g} mm "
            f"per unit), below the {MIN_RADIUS_MM:g} mm minimum (about a wavelength of light, where "
            "radiative transfer no longer applies); set mesh.scale to the millimetres per file "
            "unit (1000 for a file in metres, 10 in centimetres) or make the shape larger.")
    if radius > MAX_RADIUS_MM:
        raise FieldError(
            "mesh.scale", f"{source} is {radius:.3g} mm in bounding radius (mesh.scale = {scale:g}), "
            f"above the {MAX_RADIUS_MM:g} mm (1 km) maximum (float32 positions lose millimetre "
            "precision); set mesh.scale to the millimetres per file unit (0.001 for a file in "
            "micrometres).")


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
        ValueError: no faces, non-finite vertices, more than :data:`MAX_FACES` faces, a bounding
            radius outside [:data:`MIN_RADIUS_MM`, :data:`MAX_RADIUS_MM`], zero surface area,
            ``uv_mode = "file"`` on a mesh without UVs; all before the weld and the atlas.
    """
    if len(tm.faces) == 0:
        raise FieldError("mesh", f"{source} has no faces.")
    if not (_is_real(scale) and np.isfinite(scale) and scale > 0):
        raise FieldError("mesh.scale", f"millimetres per unit must be > 0, got {scale!r}.")
    if uv_mode not in ("auto", "xatlas", "spherical", "file"):
        raise FieldError("mesh.uv", f"unknown mode {uv_mode!r}; use auto, xatlas, spherical or file.")
    atlas_resolution = _check_atlas_resolution(atlas_resolution)
    field_ = "mesh" if source.startswith("builtin:") else "mesh.path"
    if len(tm.faces) > MAX_FACES:
        raise FieldError(field_, _faces_message(f"{source} has", len(tm.faces),
                                                "decimate it (e.g. Blender's Decimate modifier)"))
    file_uv = _file_uvs(tm)
    if uv_mode == "xatlas" or (uv_mode == "auto" and file_uv is None):
        if len(tm.faces) > MAX_ATLAS_FACES:  # before the weld: uv_atlas would refuse it later
            raise FieldError("mesh.uv", _atlas_faces_message(len(tm.faces)))
    verts = np.asarray(tm.vertices, float) * scale + np.asarray(translate, float)
    faces = np.asarray(tm.faces, np.int64)
    if not np.all(np.isfinite(verts)):
        raise FieldError("mesh", f"{source} has non-finite vertex positions.")
    if faces.min() < 0 or faces.max() >= len(verts):
        raise FieldError(field_, f"{source} has faces that reference missing vertices (index "
                         f"{int(faces.max())}, {len(verts)} vertices); export the mesh again.")
    _check_extent(verts, faces, source, field_, scale)

    merged = trimesh.Trimesh(verts, faces, process=False)
    merged.merge_vertices()
    watertight = bool(merged.is_watertight and merged.is_winding_consistent)
    volume = float(merged.volume) if watertight else 0.0
    if watertight and not abs(volume) > MIN_VOLUME_RATIO * float(merged.area) ** 1.5:
        raise FieldError(field_, f"{source} is closed but encloses {abs(volume):.3g} mm³ for "
                         f"{float(merged.area):.3g} mm² of surface: no interior for the medium "
                         "(coplanar or folded faces); export the solid itself.")
    if volume < 0:  # inside-out: flip so normals point outward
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

    if uv_mode == "file" and file_uv is None:
        raise InputError(f"mesh.uv = 'file' but {source} has no per-vertex UVs.")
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
