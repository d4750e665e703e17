"""The baked local-thickness map (Barré-Brisebois & Bouchard, GDC 2011): ambient occlusion of
the inverted normals, computed per vertex by Mitsuba ray casts into the mesh and interpolated at
the screen samples.

The talk bakes "ambient occlusion with inverted normals" and stores the *inverted* result, so
the map is bright where the object is thin (the light gets through) — the shader multiplies by
it. Here, per (welded) vertex with outward normal n:

    τ = Σ_k max(0, 1 − h_k / D) / K

over K cosine-weighted directions of the hemisphere around −n (a golden-angle spiral on the
unit disk, lifted to the hemisphere: stratified, the same set at every vertex), h_k the distance
from the vertex (moved 1e-4·radius inwards) to the mesh along direction k (inf on a miss: an open
mesh's hole is not thickness) and D the occlusion distance (default: the object's bounding
radius). That is 1 − AO with AO's usual linear distance fall-off: a ray meeting the far side at
once counts fully, one meeting it at D or beyond not at all. τ ∈ [0, 1]; bright = thin.

Closed forms (cosine-weighted, μ = cos θ with density 2μ): inside a sphere of radius R every
direction's chord is h = 2Rμ, so τ = a²/3 for a = D/(2R) ≤ 1 and 1 − 2/(3a) beyond; on a slab of
thickness T (D ≥ T), h = T/μ, so τ = (1 − T/D)².

Unity HDRP's thin-mode thickness map is this map inverted (bright = thick): m = 1 − τ.

Cost: V·K rays once per mesh (cached by mesh, K and D), then one camera ray per screen sample to
interpolate (cached by scene view). Conventions: NumPy; lengths in mm; [Hk, Wk] screen arrays,
zeros off the object.
"""

from __future__ import annotations

import numpy as np

from ..errors import FieldError
from ..meshes import MeshData
from .gbuffer import interpolate, welded_index
from .raycast import RayCaster

__all__ = ["hemisphere_directions", "vertex_local_thickness", "screen_local_thickness",
           "local_thickness_of_distances", "DEFAULT_RAYS"]

DEFAULT_RAYS = 64
#: rays cast per Mitsuba call
_CHUNK = 1 << 18
_GOLDEN = np.pi * (3.0 - np.sqrt(5.0))


def hemisphere_directions(k: int) -> np.ndarray:
    """[K, 3] cosine-weighted unit directions about +z: the golden-angle spiral r_i = √((i + ½)/K),
    φ_i = i·(3 − √5)π on the unit disk, lifted to z = √(1 − r²) (Malley's method)."""
    if k < 1:
        raise FieldError("thickness_rays", f"need at least one ray per vertex, got {k}.")
    i = np.arange(k)
    r = np.sqrt((i + 0.5) / k)
    phi = i * _GOLDEN
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(np.maximum(1.0 - r * r, 0.0))], -1)


def _frames(n: np.ndarray):
    """Orthonormal tangents (t, b) [V, 3] for unit normals n [V, 3]."""
    x_axis, y_axis = np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    helper = np.where(np.abs(n[:, :1]) < 0.9, x_axis, y_axis)
    t = np.cross(n, helper)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-20)
    return t, np.cross(n, t)


def local_thickness_of_distances(h: np.ndarray, distance: float) -> np.ndarray:
    """τ [...] = mean over the last axis of max(0, 1 − h/D) (h: inf on a miss)."""
    return np.clip(1.0 - np.asarray(h, np.float64) / float(distance), 0.0, 1.0).mean(-1)


def vertex_local_thickness(rc: RayCaster, rays: int = DEFAULT_RAYS,
                           distance: float | None = None) -> np.ndarray:
    """[V] τ per vertex of the scene's mesh (see the module docstring); ``distance`` None: the
    object's bounding radius. Vertices sharing a position and a normal (UV seams) share a value."""
    mesh: MeshData = rc.scene.mesh
    _, radius = mesh.bounding_sphere
    dist = float(radius if distance is None or distance <= 0 else distance)
    # one evaluation per (position, normal) class: seams get identical values, hard edges not
    weld = welded_index(mesh)
    nrm = mesh.normals / np.maximum(np.linalg.norm(mesh.normals, axis=1, keepdims=True), 1e-20)
    key = np.concatenate([weld[:, None].astype(np.float64), np.round(nrm, 5)], 1)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    p = np.asarray(mesh.vertices, np.float64)[first]
    n = nrm[first]
    t, b = _frames(n)
    local = hemisphere_directions(rays)  # [K, 3], +z = the inward normal
    inward = -n
    # d = x t + y b + z (−n): the cosine-weighted hemisphere around the inverted normal
    d = (local[None, :, 0:1] * t[:, None] + local[None, :, 1:2] * b[:, None]
         + local[None, :, 2:3] * inward[:, None]).reshape(-1, 3)
    o = np.repeat(p + inward * (1e-4 * (1.0 + radius)), rays, axis=0)
    h = np.empty(len(o))
    for s in range(0, len(o), _CHUNK):
        h[s:s + _CHUNK] = rc.first_hit(o[s:s + _CHUNK], d[s:s + _CHUNK], target="volume").t
    tau = local_thickness_of_distances(h.reshape(-1, rays), dist)
    return tau[np.asarray(inverse).reshape(-1)]


def screen_local_thickness(rc: RayCaster, vertex_tau: np.ndarray,
                           supersample: int = 1) -> np.ndarray:
    """[Hk, Wk] the per-vertex map interpolated at every (sub-)pixel's first hit (zeros off the
    object, the same coverage as the screen G-buffer's mask)."""
    scene = rc.scene
    w, h = scene.resolution
    k = int(supersample)
    o, d = rc.camera_rays(k)
    hv = rc.first_hit(o, d, target="volume")
    mask = hv.hit & (hv.t < rc.opaque_depth(o, d))
    tau = np.where(mask, interpolate(scene.mesh, vertex_tau, hv.prim, hv.bary), 0.0)
    return tau.reshape(h * k, w * k).astype(np.float32)
