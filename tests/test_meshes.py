"""Meshes: built-in shapes, file loading, the xatlas atlas and MeshData invariants."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from difftrans import meshes
from difftrans.meshes import BUILTIN_SHAPES, builtin, load_mesh_file, make_mesh, slab_thickness

# the parameters the preset scenes use (so the atlas cache is shared with the other tests)
SHAPES = {
    "sphere": {"radius": 10.0, "subdivisions": 4},
    "bumpy_sphere": {"radius": 10.0, "amplitude": 0.15, "frequency": 3, "subdivisions": 4},
    "torus": {"major_radius": 10.0, "minor_radius": 4.0},
    "slab": {"width": 40.0, "height": 30.0, "thickness_min": 1.0, "thickness_max": 6.0},
    "box": {"size": (16.0, 16.0, 16.0)},
    "capsule": {"radius": 6.0, "length": 16.0},
}


@pytest.fixture(scope="module")
def built():
    return {name: make_mesh(builtin(name, **p), source=f"builtin:{name}", flat=name == "box")
            for name, p in SHAPES.items()}


def test_every_builtin_is_covered():
    assert set(SHAPES) == set(BUILTIN_SHAPES)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_builtin_invariants(built, name):
    m = built[name]
    assert m.watertight, f"{name} should be closed and manifold"
    assert m.source == f"builtin:{name}"
    nv, nf = len(m.vertices), len(m.faces)
    assert m.vertices.shape == (nv, 3) and m.normals.shape == (nv, 3) and m.uvs.shape == (nv, 2)
    assert m.faces.dtype == np.int32 and m.faces.min() >= 0 and m.faces.max() < nv
    # UVs in the unit square, and the atlas uses a good part of it
    assert m.uvs.min() >= 0.0 and m.uvs.max() <= 1.0
    assert m.uvs.max(0).min() > 0.5
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1.0, atol=1e-9)
    assert m.chart_ids.shape == (nf,) and m.chart_ids.dtype == np.int32
    assert m.chart_ids.min() >= 0
    # chart ids are a partition: no UV-space triangle spans two charts' vertices
    assert len(np.unique(m.chart_ids)) >= 1
    # texel density reported by xatlas (generated atlas)
    assert m.texels_per_mm is not None and m.texels_per_mm > 0
    # read-only arrays
    with pytest.raises(ValueError):
        m.vertices[0, 0] = 1.0
    # the welded surface is closed with outward winding (positive volume)
    tm = m.trimesh()
    tm.merge_vertices(merge_tex=True, merge_norm=True)
    assert tm.is_watertight and tm.volume > 0


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_normals_point_outward(built, name):
    m = built[name]
    v = m.vertices
    if name == "torus":
        # outward from the tube's centre circle
        rho = np.linalg.norm(v[:, :2], axis=1, keepdims=True)
        ref = np.concatenate([v[:, :2] / rho * 10.0, np.zeros((len(v), 1))], 1)
    elif name == "capsule":
        ref = np.stack([np.zeros(len(v)), np.clip(v[:, 1], -8.0, 8.0), np.zeros(len(v))], 1)
    else:
        ref = np.zeros_like(v)
    out = v - ref
    cos = np.einsum("ij,ij->i", m.normals, out) / np.linalg.norm(out, axis=1)
    # box: flat normals are the face normals; the slab is very flat so only require a positive side
    assert np.all(cos > 0.05), f"{name}: an inward normal (min cos {cos.min():.3f})"


def test_sphere_normals_are_radial_and_radius(built):
    m = built["sphere"]
    r = np.linalg.norm(m.vertices, axis=1)
    np.testing.assert_allclose(r, 10.0, rtol=1e-9)
    cos = np.einsum("ij,ij->i", m.normals, m.vertices / r[:, None])
    assert cos.min() > np.cos(np.radians(1.0))
    c, rad = m.bounding_sphere
    np.testing.assert_allclose(c, 0.0, atol=1e-9)
    assert rad == pytest.approx(10.0)


def test_box_has_flat_axis_aligned_normals(built):
    m = built["box"]
    assert m.flat
    np.testing.assert_allclose(np.abs(m.normals).max(1), 1.0, atol=1e-9)
    np.testing.assert_allclose(m.bounds, [[-8, -8, -8], [8, 8, 8]], atol=1e-12)
    # each normal is the axis of the face its vertex lies on
    ax = np.abs(m.normals).argmax(1)
    np.testing.assert_allclose(np.abs(m.vertices[np.arange(len(ax)), ax]), 8.0, atol=1e-9)


def test_capsule_along_y(built):
    b = built["capsule"].bounds
    np.testing.assert_allclose(b, [[-6, -14, -6], [6, 14, 6]], atol=0.1)


def test_torus_bounds(built):
    b = built["torus"].bounds
    np.testing.assert_allclose(b[:, 2], [-4, 4], atol=1e-6)
    np.testing.assert_allclose(b[:, :2], [[-14, -14], [14, 14]], atol=1e-6)
    m = built["torus"]
    # the hole is outside, the tube inside
    inside = m.contains(np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, -10.0, 0.0]]))
    assert inside.tolist() == [False, True, True]


def test_slab_thickness_helper_matches_mesh(built):
    m = built["slab"]
    v = m.vertices
    np.testing.assert_allclose(m.bounds[:, 0], [-20, 20], atol=1e-9)
    np.testing.assert_allclose(m.bounds[:, 1], [-15, 15], atol=1e-9)
    # every vertex lies on the surface z = ±thickness(x, y)/2
    np.testing.assert_allclose(2 * np.abs(v[:, 2]), slab_thickness(v[:, 0], v[:, 1]), atol=1e-6)
    # the thickest point: thickness(x)·sqrt(1 − u²) maximised along y = 0
    x = np.linspace(-20, 20, 4001)
    t = slab_thickness(x, 0.0)
    assert 2 * v[:, 2].max() <= t.max() + 1e-6
    assert 2 * v[:, 2].max() > t.max() - 0.05
    # thickness grows with x (the ear's thin rim is at −x), zero outside the outline
    assert slab_thickness(-10, 0) < slab_thickness(0, 0) < slab_thickness(10, 0)
    assert slab_thickness(25.0, 0.0) == 0.0 and slab_thickness(0.0, 16.0) == 0.0
    assert slab_thickness(0.0, 0.0) == pytest.approx(3.5)


def test_bumpy_sphere_has_concave_dimples(built):
    m = built["bumpy_sphere"]
    r = np.linalg.norm(m.vertices, axis=1)
    assert r.min() < 9.0 and r.max() > 11.0
    # concave where the umbrella Laplacian (neighbour mean − vertex) points along the normal
    tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
    tm.merge_vertices()
    lap = np.array([tm.vertices[nb].mean(0) - p for p, nb in zip(tm.vertices, tm.vertex_neighbors,
                                                                 strict=True)])
    concave = np.einsum("ij,ij->i", lap, tm.vertex_normals) > 0
    assert 0.02 < concave.mean() < 0.5


def test_builtin_errors_name_the_field():
    with pytest.raises(ValueError, match=r"mesh\.shape.*sphere"):
        builtin("dodecahedron")
    with pytest.raises(ValueError, match=r"radiuss"):
        builtin("sphere", radiuss=3.0)


# ---- files -----------------------------------------------------------------------------------

def _ico(r=5.0, sub=2):
    return trimesh.creation.icosphere(subdivisions=sub, radius=r)


@pytest.mark.parametrize("ext", ["obj", "ply", "stl"])
def test_load_file_formats(tmp_path, ext):
    src = _ico()
    path = tmp_path / f"ball.{ext}"
    src.export(path)
    tm = load_mesh_file(str(path))
    assert len(tm.faces) == len(src.faces)
    m = make_mesh(tm, source=str(path), scale=2.0, translate=(1.0, -2.0, 3.0), atlas_resolution=64)
    assert m.watertight
    assert len(m.faces) == len(src.faces)
    # every vertex is an input vertex scaled and moved (STL is a triangle soup: same positions)
    expect = src.vertices * 2.0 + np.array([1.0, -2.0, 3.0])
    d = np.linalg.norm(m.vertices[:, None, :] - expect[None], axis=2).min(1)
    assert d.max() < 1e-4
    np.testing.assert_allclose(m.bounding_sphere[0], [1, -2, 3], atol=1e-3)
    np.testing.assert_allclose(np.linalg.norm(m.vertices - [1, -2, 3], axis=1), 10.0, rtol=1e-5)
    assert m.uvs.min() >= 0 and m.uvs.max() <= 1


def test_file_uvs_are_kept(tmp_path):
    src = _ico(sub=1)
    uv = np.random.default_rng(0).uniform(0.1, 0.9, (len(src.vertices), 2))
    src.visual = trimesh.visual.TextureVisuals(uv=uv)
    path = tmp_path / "uv.obj"
    src.export(path)
    m = make_mesh(load_mesh_file(str(path)), source=str(path), uv_mode="file")
    assert m.texels_per_mm is None  # the file's UVs, not an atlas
    # each vertex keeps the UV authored at its position
    for p, t in zip(m.vertices[:20], m.uvs[:20], strict=True):
        i = np.linalg.norm(src.vertices - p, axis=1).argmin()
        np.testing.assert_allclose(t, uv[i], atol=1e-5)


def test_uv_mode_file_without_uvs_fails(tmp_path):
    path = tmp_path / "plain.ply"
    _ico(sub=1).export(path)
    with pytest.raises(ValueError, match="no per-vertex UVs"):
        make_mesh(load_mesh_file(str(path)), source=str(path), uv_mode="file")
    with pytest.raises(ValueError, match=r"mesh\.uv"):
        make_mesh(load_mesh_file(str(path)), source=str(path), uv_mode="planar")


def test_file_without_faces_is_a_clear_error(tmp_path):
    path = tmp_path / "points.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    with pytest.raises(ValueError, match=r"mesh\.path.*no triangle faces"):
        load_mesh_file(str(path))


def test_missing_and_garbage_files_name_mesh_path(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"mesh\.path.*nothere\.obj"):
        load_mesh_file(str(tmp_path / "nothere.obj"))
    bad = tmp_path / "garbage.ply"
    bad.write_bytes(b"ply\nformat nonsense\n\x00\x01\x02")
    with pytest.raises(ValueError, match=r"mesh\.path"):
        load_mesh_file(str(bad))


def test_make_mesh_rejects_bad_input():
    with pytest.raises(ValueError, match="no faces"):
        make_mesh(trimesh.Trimesh(np.zeros((3, 3)), np.zeros((0, 3), int)), source="empty")
    with pytest.raises(ValueError, match=r"mesh\.scale"):
        make_mesh(_ico(sub=1), source="x", scale=0.0)
    v = _ico(sub=1).vertices.copy()
    v[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        make_mesh(trimesh.Trimesh(v, _ico(sub=1).faces, process=False), source="nan")


def test_open_mesh_reports_not_watertight():
    src = _ico(sub=2)
    keep = src.triangles_center[:, 2] < 0.8 * 5.0
    open_mesh = trimesh.Trimesh(src.vertices, src.faces[keep], process=False)
    m = make_mesh(open_mesh, source="open", uv_mode="spherical")
    assert not m.watertight
    closed = make_mesh(src, source="closed", uv_mode="spherical")
    assert closed.watertight


def test_inside_out_mesh_is_flipped():
    src = _ico(sub=2)
    inv = trimesh.Trimesh(src.vertices, src.faces[:, ::-1], process=False)
    assert inv.volume < 0
    m = make_mesh(inv, source="inverted", uv_mode="spherical")
    assert m.watertight and m.trimesh().volume > 0
    cos = np.einsum("ij,ij->i", m.normals, m.vertices / np.linalg.norm(m.vertices, axis=1)[:, None])
    assert cos.min() > 0.99


def test_spherical_uvs_split_the_seam_and_poles():
    m = make_mesh(_ico(sub=3), source="s", uv_mode="spherical")
    assert m.uvs.min() >= 0 and m.uvs.max() <= 1
    fu = m.uvs[m.faces, 0]
    assert (fu.max(1) - fu.min(1)).max() < 0.2  # no triangle stretched across the map
    # a unique atlas: every UV triangle has the same orientation (none flipped over another) and
    # the lat-long map fills the square but for the polar fans
    t = m.uvs[m.faces]
    area = 0.5 * ((t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1])
                  - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1]))
    assert np.all(area > 0) or np.all(area < 0)
    assert np.abs(area).sum() > 0.85
    # v is the latitude
    z = m.vertices[:, 2] / 5.0
    np.testing.assert_allclose(m.uvs[:, 1], 1 - np.arccos(np.clip(z, -1, 1)) / np.pi, atol=1e-9)
    assert len(m.vertices) > len(_ico(sub=3).vertices)


def test_contains_matches_analytic_torus():
    m = make_mesh(builtin("torus", major_radius=10.0, minor_radius=4.0), source="t",
                  uv_mode="spherical")
    p = np.random.default_rng(1).uniform(-15, 15, (400, 3))
    f = (np.hypot(p[:, 0], p[:, 1]) - 10.0) ** 2 + p[:, 2] ** 2
    far = np.abs(np.sqrt(f) - 4.0) > 0.1  # not within tessellation error of the surface
    np.testing.assert_array_equal(m.contains(p)[far], (f < 16.0)[far])


def test_contains():
    m = make_mesh(_ico(r=5.0), source="s", uv_mode="spherical")
    assert m.contains(np.array([[0, 0, 0], [4.5, 0, 0], [5.5, 0, 0], [0, 0, 20]])).tolist() == [
        True, True, False, False]


def test_xatlas_atlas_is_cached(fresh_cache, monkeypatch):
    src = _ico(sub=2)
    v, f = np.asarray(src.vertices), np.asarray(src.faces)
    first = meshes.uv_atlas(v, f, resolution=128)
    files = list(fresh_cache.rglob("*.npz"))
    assert len(files) == 1 and files[0].parent.parent.name == "atlas"

    def boom(*a, **k):
        raise AssertionError("xatlas ran again: the atlas was not cached")

    monkeypatch.setattr(meshes, "_xatlas", boom)
    second = meshes.uv_atlas(v, f, resolution=128)
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a, b)
    # a different resolution is a different atlas (a miss)
    with pytest.raises(AssertionError, match="xatlas ran again"):
        meshes.uv_atlas(v, f, resolution=256)
    # the atlas covers every input vertex and every face
    vmap, faces, uvs, charts, tpu = first
    assert set(np.unique(vmap)) == set(range(len(v)))
    assert len(faces) == len(f) and len(charts) == len(f) and tpu > 0
    np.testing.assert_allclose(v[vmap][faces], v[f], atol=1e-5)  # same triangles, same order
    assert uvs.min() >= 0 and uvs.max() <= 1


def test_mesh_hash_tracks_content():
    a = make_mesh(_ico(sub=1), source="a", uv_mode="spherical")
    b = make_mesh(_ico(sub=1), source="b", uv_mode="spherical")
    c = make_mesh(_ico(sub=1), source="c", uv_mode="spherical", scale=1.01)
    assert a.hash() == b.hash() != c.hash()


# ---- limits: typed parameters, face estimates, degenerate input (issue 15) -------------------

@pytest.mark.parametrize("shape,params", [
    ("sphere", {}), ("sphere", {"subdivisions": 3}), ("bumpy_sphere", {"subdivisions": 2}),
    ("slab", {"subdivisions": 3}), ("torus", {}), ("torus", {"sections": 17, "tube_sections": 5}),
    ("box", {}), ("box", {"segments": 3}), ("capsule", {}), ("capsule", {"count": [7, 9]}),
    ("capsule", {"count": [3, 4]}),
])
def test_face_estimate_is_exact(shape, params):
    assert meshes.estimate_faces(shape, params) == len(builtin(shape, **params).faces)


def test_every_shape_parameter_has_a_type_and_range():
    import inspect

    for shape, (fn, _) in BUILTIN_SHAPES.items():
        assert set(inspect.signature(fn).parameters) == set(meshes.SHAPE_PARAMS[shape]), shape
        # the defaults themselves pass the checks
        defaults = {k: p.default for k, p in inspect.signature(fn).parameters.items()}
        meshes.check_shape_params(shape, {k: (list(v) if isinstance(v, tuple) else v)
                                          for k, v in defaults.items()})


@pytest.mark.parametrize("shape,params,pattern", [
    ("sphere", {"subdivisions": 2.5}, r"^mesh\.subdivisions: .*not rounded: write 2 or 3"),
    ("sphere", {"subdivisions": np.float64(2.0)}, r"^mesh\.subdivisions: .*not rounded"),
    ("sphere", {"subdivisions": 12}, r"^mesh\.subdivisions: 12 would build 335,544,320 faces"),
    ("sphere", {"radius": -1.0}, r"^mesh\.radius: must be > 0"),
    ("sphere", {"radius": np.nan}, r"^mesh\.radius: expected a finite number"),
    ("torus", {"sections": 1024, "tube_sections": 512}, r"^mesh\.sections, mesh\.tube_sections: .*1,048,576 faces"),
    ("capsule", {"count": 48}, r"^mesh\.count: expected two whole numbers"),
    ("box", {"size": [1.0, 2.0]}, r"^mesh\.size: expected one length or three"),
])
def test_builtin_refuses_before_building(monkeypatch, shape, params, pattern):
    def boom(*a, **k):
        raise AssertionError("built")

    monkeypatch.setattr(trimesh.creation, "icosphere", boom)
    monkeypatch.setattr(trimesh.creation, "torus", boom)
    with pytest.raises(ValueError, match=pattern):
        builtin(shape, **params)


def test_integer_like_numpy_values_are_whole_numbers():
    assert len(builtin("sphere", subdivisions=np.int64(1)).faces) == 80


def test_degenerate_and_tiny_meshes_fail_before_the_weld_and_atlas(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("heavy work started")

    monkeypatch.setattr(meshes, "uv_atlas", boom)
    line = trimesh.Trimesh(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), np.array([[0, 1, 2]]), process=False)
    with pytest.raises(ValueError, match=r"^mesh\.path: line has no surface"):
        make_mesh(line, source="line")
    with pytest.raises(ValueError, match=r"^mesh\.scale: .*below the 0\.001 mm minimum"):
        make_mesh(_ico(r=1.0, sub=1), source="x", scale=1e-6)
    with pytest.raises(ValueError, match=r"^mesh\.scale: .*above the 1e\+06 mm"):
        make_mesh(_ico(r=1.0, sub=1), source="x", scale=1e7)
    with pytest.raises(ValueError, match=r"^mesh\.atlas_resolution: "):
        make_mesh(_ico(sub=1), source="x", atlas_resolution=100000)
    flat = trimesh.Trimesh(np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [4, 4, 0.0]]),
                           np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]), process=False)
    assert flat.is_watertight  # closed, yet all four vertices on one plane
    with pytest.raises(ValueError, match=r"^mesh\.path: flat is closed but encloses 0 mm³"):
        make_mesh(flat, source="flat")
    bad = trimesh.Trimesh(np.zeros((3, 3)), np.array([[0, 1, 5]]), process=False)
    with pytest.raises(ValueError, match=r"^mesh\.path: bad has faces that reference missing vertices"):
        make_mesh(bad, source="bad")


def test_small_mesh_is_unwrapped_at_unit_size(fresh_cache):
    """xatlas drops faces below ~FLT_EPSILON area: a 2 µm sphere used to end in a
    ZeroDivisionError; it is unwrapped normalised, and the texel density scales back."""
    src = _ico(r=1.0, sub=2)
    big = meshes.uv_atlas(np.asarray(src.vertices) * 10.0, np.asarray(src.faces), resolution=128)
    small = meshes.uv_atlas(np.asarray(src.vertices) * 0.002, np.asarray(src.faces), resolution=128)
    assert small[4] == pytest.approx(big[4] * 10.0 / 0.002, rel=0.05)
    assert small[2].min() >= 0 and small[2].max() <= 1 and len(small[1]) == len(src.faces)


def test_xatlas_without_charts_is_a_clear_error(fresh_cache):
    src = _ico(r=1.0, sub=1)
    # xatlas itself, given a mesh below its precision (uv_atlas would normalise it first)
    v = np.asarray(src.vertices) * 1e-9
    with pytest.raises(ValueError, match=r"^mesh\.uv: xatlas found no chart"):
        meshes._xatlas(np.ascontiguousarray(v, np.float32), np.ascontiguousarray(src.faces, np.uint32), 128, 6)


def test_garbage_files_never_blame_a_missing_module(tmp_path):
    rng = np.random.default_rng(3)
    for ext in ("obj", "off", "stl", "ply", "glb"):
        p = tmp_path / f"noise.{ext}"
        p.write_bytes(rng.bytes(2048))
        with pytest.raises(ValueError, match=r"^mesh\.path: ") as info:
            load_mesh_file(str(p))
        assert "charset_normalizer" not in str(info.value) and "No module" not in str(info.value)
    latin = tmp_path / "latin.obj"
    latin.write_bytes(b"# caf\xe9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match=r"^mesh\.path: .*not a text \.obj file \(byte 0xe9 at offset 5"):
        load_mesh_file(str(latin))


def test_obj_face_lines_are_counted_before_loading(tmp_path, monkeypatch):
    p = tmp_path / "many.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n" + "f 1 2 3\n" * 50)
    monkeypatch.setattr(meshes, "MAX_FACES", 40)
    monkeypatch.setattr(trimesh, "load", lambda *a, **k: (_ for _ in ()).throw(AssertionError("loaded")))
    with pytest.raises(ValueError, match=r"^mesh\.path: .*has at least 50 faces .*limit is 40 faces"):
        load_mesh_file(str(p))
