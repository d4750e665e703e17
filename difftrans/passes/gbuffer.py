"""Screen-space passes by Mitsuba ray casting: G-buffer, view-ray thickness, curvature, and
ray-cast references per light.

Conventions: NumPy in, NumPy out (arrays become JAX arrays in :mod:`difftrans.passes.build`);
buffers ``[H·k, W·k, ...]`` at k×k sub-pixel centres, row 0 at the top; lengths in mm; pixels off
the object hold zeros. Distances along a camera ray are measured from the camera centre.
"""

from __future__ import annotations

import numpy as np

from ..errors import FieldError
from ..meshes import MeshData
from ..scene import Light, Scene
from ..truth.mitsuba_scene import camera_inside
from .raycast import RayCaster

__all__ = ["screen_buffers", "view_thickness", "vertex_curvature", "light_exact",
           "interpolate", "welded_index", "occluder_sphere"]


def welded_index(mesh: MeshData) -> np.ndarray:
    """[V] index of each vertex's position class (vertices split by UV seams share one)."""
    _, inverse = np.unique(np.round(mesh.vertices, 7), axis=0, return_inverse=True)
    return inverse.reshape(-1)


def vertex_curvature(mesh: MeshData) -> np.ndarray:
    """[V] mean curvature per vertex, mm⁻¹ (positive on convex parts).

    Edge-based estimate: the normal curvature along edge (i, j) is
    κ_ij = (n_j − n_i)·(p_j − p_i) / |p_j − p_i|², averaged over the edges at each vertex
    (over edge directions this averages to the mean curvature (κ1 + κ2)/2). Exact (1/R) on a
    sphere with exact normals; 0 on flat faces.
    """
    weld = welded_index(mesh)
    nw = weld.max() + 1
    pos = np.zeros((nw, 3))
    nor = np.zeros((nw, 3))
    pos[weld] = mesh.vertices
    np.add.at(nor, weld, mesh.normals)
    nor /= np.maximum(np.linalg.norm(nor, axis=1, keepdims=True), 1e-20)
    f = weld[mesh.faces]
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    edges = edges[edges[:, 0] != edges[:, 1]]
    i, j = edges[:, 0], edges[:, 1]
    dp = pos[j] - pos[i]
    dn = nor[j] - nor[i]
    k = np.einsum("ij,ij->i", dn, dp) / np.maximum(np.einsum("ij,ij->i", dp, dp), 1e-20)
    acc = np.zeros(nw)
    cnt = np.zeros(nw)
    np.add.at(acc, i, k)
    np.add.at(acc, j, k)
    np.add.at(cnt, i, 1)
    np.add.at(cnt, j, 1)
    kw = acc / np.maximum(cnt, 1)
    return kw[weld]


def interpolate(mesh: MeshData, attr: np.ndarray, prim: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of a per-vertex attribute [V, ...] at hits (prim, (b1, b2))."""
    tri = mesh.faces[np.clip(prim, 0, len(mesh.faces) - 1)]
    b1, b2 = bary[:, 0], bary[:, 1]
    b0 = 1.0 - b1 - b2
    a = np.asarray(attr)
    shape = (-1,) + (1,) * (a.ndim - 1)
    return (b0.reshape(shape) * a[tri[:, 0]] + b1.reshape(shape) * a[tri[:, 1]]
            + b2.reshape(shape) * a[tri[:, 2]])


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-20)


def screen_buffers(rc: RayCaster, supersample: int = 1, curvature: bool = False) -> dict[str, np.ndarray]:
    """The screen G-buffer as a dict of arrays (see :class:`~difftrans.render.buffers.Screen`)."""
    scene = rc.scene
    mesh = scene.mesh
    w, h = scene.resolution
    k = int(supersample)
    if k < 1 or k > 8:
        raise FieldError("supersample", f"sub-samples per pixel side must be 1..8, got {supersample!r}.")
    o, d = rc.camera_rays(k)
    hv = rc.first_hit(o, d, target="volume")
    t_op = rc.opaque_depth(o, d)
    mask = hv.hit & (hv.t < t_op)
    p = np.where(mask[:, None], hv.p, 0.0)
    ns = _unit(interpolate(mesh, mesh.normals, hv.prim, hv.bary))
    ng = _unit(hv.n_geo)
    # face the shading normal the same side as the geometric one (never flip an outward normal)
    uv = interpolate(mesh, mesh.uvs, hv.prim, hv.bary)
    view = _unit(-d)
    m3 = mask[:, None]
    out = {
        "mask": mask.astype(np.float32),
        "position": p,
        "normal": np.where(m3, ns, 0.0),
        "geo_normal": np.where(m3, ng, 0.0),
        "uv": np.where(mask[:, None], uv, 0.0),
        "view": np.where(m3, view, 0.0),
        "distance": np.where(mask, hv.t, 0.0),
    }
    if curvature:
        kv = vertex_curvature(mesh)
        out["curvature"] = np.where(mask, interpolate(mesh, kv, hv.prim, hv.bary), 0.0)
    # the projection screen-space post stages need: linear view depth and the focal length in
    # sub-pixels (Mitsuba's fov is horizontal, fov_axis = "x"; principal point at the centre)
    cam = scene.camera
    axis = _unit(np.asarray(cam.target, np.float64) - np.asarray(cam.origin, np.float64))
    out["depth"] = np.where(mask, (p - np.asarray(cam.origin, np.float64)) @ axis, 0.0)
    shape = (h * k, w * k)
    arrays = {name: a.reshape(shape + a.shape[1:]).astype(np.float32) for name, a in out.items()}
    arrays["focal"] = np.asarray(0.5 * w * k / np.tan(np.radians(cam.fov) / 2.0), np.float32)
    return arrays


def _depth_sums(ts: np.ndarray, enter: np.ndarray, limit: np.ndarray):
    """(Σ back-face depths, Σ front-face depths) per ray, each clamped to ``limit``: the two
    additively blended render targets of the volume-fog technique."""
    tc = np.minimum(ts, limit[:, None])
    finite = np.isfinite(ts)
    return (np.where(finite & ~enter, tc, 0.0).sum(1), np.where(finite & enter, tc, 0.0).sum(1))


def _segment_lengths(ts: np.ndarray, enter: np.ndarray, limit: np.ndarray, start_inside: np.ndarray):
    """Σ exits − Σ entries with every crossing distance clamped to ``limit``; and a validity flag
    (entries and exits pair up, given whether the ray starts inside)."""
    back, front = _depth_sums(ts, enter, limit)
    finite = np.isfinite(ts)
    n_in = (finite & enter).sum(1)
    n_out = (finite & ~enter).sum(1)
    balance = n_in - n_out + start_inside.astype(int)
    return back - front, balance == 0


def view_thickness(rc: RayCaster, supersample: int = 1, max_hits: int = 64) -> dict[str, np.ndarray]:
    """View-ray thickness through the volume, clamped at opaque surfaces (the seed's
    "intersection solution"); correct for concave meshes and a camera inside the volume."""
    scene = rc.scene
    w, h = scene.resolution
    k = int(supersample)
    o, d = rc.camera_rays(k)
    t_op = rc.opaque_depth(o, d)
    ts, enter = rc.volume_crossings(o, d, max_hits=max_hits)
    # whether rays start inside comes from the camera's position (a closed mesh's parity test),
    # not from the first crossing: through the hole of an open mesh the first crossing is an
    # exit too, and must be reported invalid rather than as a camera inside the volume
    start_inside = np.full(len(o), camera_inside(scene))
    limit = np.where(np.isfinite(t_op), t_op, np.inf)
    thick, ok = _segment_lengths(ts, enter, limit, start_inside)
    back, front = _depth_sums(ts, enter, limit)
    # a ray through a vertex or along an edge can slip between triangles (float ray-triangle
    # tests are not watertight) and lose a crossing: retry unpaired rays moved sideways by
    # 1e-4 of the object's size (an open mesh's holes stay unpaired)
    _, radius = scene.mesh.bounding_sphere
    for attempt in range(2):
        bad = np.nonzero(~ok)[0]
        if not len(bad):
            break
        side = _unit(np.cross(d[bad], [0.6, 0.48, 0.64] if attempt == 0 else [-0.64, 0.6, 0.48]))
        o2 = o[bad] + side * (1e-4 * (1.0 + radius))
        ts2, enter2 = rc.volume_crossings(o2, d[bad], max_hits=max_hits)
        th2, ok2 = _segment_lengths(ts2, enter2, limit[bad], start_inside[bad])
        b2, f2 = _depth_sums(ts2, enter2, limit[bad])
        thick[bad] = np.where(ok2, th2, thick[bad])
        back[bad] = np.where(ok2, b2, back[bad])
        front[bad] = np.where(ok2, f2, front[bad])
        ok[bad] = ok2
    thick = np.where(ok, np.maximum(thick, 0.0), 0.0)
    shape = (h * k, w * k)
    return {"thickness": thick.reshape(shape).astype(np.float32),
            "opaque_depth": t_op.reshape(shape).astype(np.float32),
            "valid": ok.reshape(shape).astype(np.float32),
            "back_sum": np.where(ok, back, 0.0).reshape(shape).astype(np.float32),
            "front_sum": np.where(ok, front, 0.0).reshape(shape).astype(np.float32)}


def occluder_sphere(scene: Scene) -> tuple[np.ndarray, float]:
    """(centre [3], radius) mm of a sphere enclosing the object, the opaque solids and the
    backdrop: every occluder a directional light's rays can meet."""
    pts = np.concatenate([scene.mesh.vertices] + [s.mesh.vertices for s in scene.solids])
    lo, hi = pts.min(0), pts.max(0)
    extra = []
    if scene.backdrop is not None:
        half = 0.5 * float(np.hypot(*scene.backdrop.size))
        bc = np.asarray(scene.backdrop.center, float)
        lo, hi = np.minimum(lo, bc - half), np.maximum(hi, bc + half)
        extra.append((bc, half))
    c = 0.5 * (lo + hi)
    r = float(np.linalg.norm(pts - c, axis=1).max())
    for bc, half in extra:
        r = max(r, float(np.linalg.norm(bc - c)) + half)
    return c, r


def light_rays(scene: Scene, light: Light, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays from the light towards points p [N, 3]: (origins, unit directions, distance to p)."""
    if light.type == "directional":
        c, r = scene.mesh.bounding_sphere
        dvec = np.broadcast_to(np.asarray(light.direction, float), p.shape)
        back = np.linalg.norm(p - c, axis=1) + r + 1.0
        return p - dvec * back[:, None], dvec.copy(), back
    v = p - np.asarray(light.position)
    dist = np.linalg.norm(v, axis=1)
    return np.broadcast_to(np.asarray(light.position, float), p.shape).copy(), _unit(v), dist


def light_exact(rc: RayCaster, light: Light, screen: dict[str, np.ndarray],
                max_hits: int = 32) -> dict[str, np.ndarray]:
    """Ray-cast references for one light at every object sample of the screen G-buffer (see
    :class:`~difftrans.render.buffers.LightExact`)."""
    scene = rc.scene
    mask = screen["mask"].reshape(-1) > 0
    shape = screen["mask"].shape
    out = {n: np.zeros(mask.size, np.float32) for n in ("entry_thickness", "inside_length", "visible")}
    if not mask.any():
        return {n: a.reshape(shape) for n, a in out.items()}
    p = screen["position"].reshape(-1, 3)[mask].astype(np.float64)
    o, d, dist = light_rays(scene, light, p)
    ts, enter = rc.volume_crossings(o, d, max_hits=max_hits)
    # drop the crossing at p itself (numerically within eps of dist): the segment ends at p
    eps = 1e-3 * (1.0 + dist)
    before = ts < (dist - eps)[:, None]
    ts = np.where(before, ts, np.inf)
    n_open = (before & enter).sum(1) - (before & ~enter).sum(1)  # 1 when p is inside-to-outside
    inside = (np.where(before & ~enter, ts, 0.0).sum(1) - np.where(before & enter, ts, 0.0).sum(1)
              + n_open * dist)
    first = np.where(before[:, 0], ts[:, 0], dist)
    t_op = np.full(len(p), np.inf)
    if rc.has_solids and light.type == "directional":
        # opaque occluders may lie beyond the object's bounding sphere, towards the light: start
        # those rays outside every occluder and measure from the same origin as the volume's
        c, r = occluder_sphere(scene)
        lead = np.maximum(np.linalg.norm(p - c, axis=1) + r + 1.0 - dist, 0.0)
        t_op = rc.opaque_depth(o - d * lead[:, None], d) - lead
    elif rc.has_solids:
        t_op = rc.opaque_depth(o, d)
    out["entry_thickness"][mask] = dist - first
    out["inside_length"][mask] = np.clip(inside, 0.0, None)
    out["visible"][mask] = (~before[:, 0]) & (t_op >= dist - eps)
    return {n: a.reshape(shape) for n, a in out.items()}
