"""``gltf`` export: the scene's mesh as glTF 2.0 (``difftrans_MODEL.gltf`` with the side-car
buffer ``difftrans_MODEL.bin``) and one PBR material carrying ``KHR_materials_volume``,
``KHR_materials_diffuse_transmission`` and ``KHR_materials_ior`` (plus
``KHR_materials_specular`` for a boundary without a specular lobe and ``KHR_materials_transmission``
for a volume seen through), derived from the fitted parameters and the scene's material.

The fitted side comes from the ``gltf`` blocks of the terms' engine hooks (``engine.json``'s
``engines.gltf.material``: diffuse_reflectance a, diffuse_transmittance A, attenuation_per_mm σ,
thickness_mm, transmission_factor, each with its exact flag and error); what no term supplies is
taken from the scene and marked as such. Every written value has a derivation record in the
material's ``extras.difftrans.derivation`` (``value``, ``exact``, ``error``?, ``from``):

* ``KHR_materials_diffuse_transmission``: glTF splits the non-specular light into a reflected share
  (1 − f)·baseColor and a transmitted share f·colour. With a = the fitted diffuse reflectance and
  A = the fitted transmittance at zero thickness, f = max A / (max A + max a), baseColor = a/(1 − f),
  colour = A/f: exact (both colours in [0, 1]) when max a + max A ≤ 1, else clipped (error: the
  largest clipped excess). No fitted transmission: f = 0. glTF's transmission is Lambertian on
  the back side (|n·l|), which the fitted T(t) may not be (the term's block says so).
* ``KHR_materials_volume``: Beer–Lambert attenuation exp(−σ t) through the volume.
  attenuationDistance D = 1/max σ (m) and attenuationColor = exp(−σ·D) (so σ = −ln(colour)/D
  exactly, every channel in [e⁻¹, 1]); σ is the fitted extinction (e.g. depth-map transmission's
  exponential) or, when no term fits one, the scene material's diffusion decay
  σ_tr = √(3σa σt′) (approximate: diffusion theory's leading exponential; the unscattered light
  would decay with σt, also recorded). thicknessFactor: the fitted thickness range (t_max) when a
  term has one, else the mesh's bounding-sphere diameter (approximate: a rasteriser attenuates by
  this one thickness; a path tracer uses the mesh's).
* ``KHR_materials_ior``: ior = the params' η (the scene boundary's index) — exact.
* PBR: metallicFactor 0; roughnessFactor √α for a rough-dielectric boundary (glTF's α =
  roughness²), exact; an index-matched boundary has no specular lobe: roughness 1 and
  ``KHR_materials_specular`` specularFactor 0 (exact).

Units: glTF's metres (positions, attenuationDistance, thicknessFactor: difftrans's mm / 1000);
normals as they are; TEXCOORD_0 is the atlas uv with v flipped (glTF's origin is the top-left).

The ``--scene`` (a preset name, a ``.toml`` path or a loaded :class:`~difftrans.scene.Scene`) must
be the scene the parameters were fitted on: its hash is checked against the params' ``scene_hash``
before anything is computed or written.
"""

from __future__ import annotations

import json

import numpy as np

from .. import __version__
from ..errors import FieldError
from ..paramsfile import LoadedParams
from ..render.profiles import mm_to_m, rounded
from ..scene import Scene, SceneError, load_scene
from .engine import engine_mapping

__all__ = ["GLTF_EXTENSIONS", "check_scene", "gltf_material", "gltf_files", "gltf_filenames"]

GLTF_EXTENSIONS = ("KHR_materials_volume", "KHR_materials_diffuse_transmission", "KHR_materials_ior")

_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def gltf_filenames(model_name: str) -> tuple[str, str]:
    """(the .gltf, its .bin buffer) file names."""
    return f"difftrans_{model_name}.gltf", f"difftrans_{model_name}.bin"


def check_scene(lp: LoadedParams, scene) -> Scene:
    """The scene to export, checked against the params' ``scene_hash``.

    Raises:
        FieldError: ``--scene``: none given, unloadable, or not the fitted scene.
    """
    fitted, want = lp.doc.get("scene") or "", lp.doc.get("scene_hash") or ""
    hint = f"--scene {fitted}" if fitted else "--scene PRESET|scene.toml"
    if scene is None or (isinstance(scene, str) and not scene.strip()):
        raise FieldError("--scene", "the gltf format writes the scene's mesh; give the scene the "
                         f"parameters were fitted on ({hint}).")
    if isinstance(scene, Scene):
        sc = scene
    else:
        try:
            sc = load_scene(str(scene))
        except SceneError as exc:
            raise FieldError("--scene", str(exc)) from None
    if not want:
        raise FieldError("--scene", "the params file records no scene_hash, so its scene cannot be "
                         "checked; export from a params.json that `difftrans fit` wrote.")
    if sc.hash() != want:
        raise FieldError("--scene", f"{scene if isinstance(scene, str) else sc.name!r} (scene "
                         f"{sc.name!r}, hash {sc.hash()}) is not the scene these parameters were "
                         f"fitted on ({fitted!r}, hash {want}); give that scene ({hint}; a fit run "
                         "with --res hashes its image size too: use a .toml with that "
                         "camera.resolution).")
    return sc


def _rec(value, exact: bool, source: str, err=None) -> dict:
    out = {"value": value, "exact": bool(exact), "from": source}
    if not exact:
        out["error"] = err if err is not None else "not quantified"
    return out


def _fitted(fields: dict, name: str):
    """(value array, exact, error, 'fitted') of a merged gltf field, or None."""
    f = fields.get(name)
    if f is None:
        return None
    return np.asarray(f["value"], np.float64), f["exact"], f.get("error"), "fitted (engines.gltf)"


def gltf_material(lp: LoadedParams, scene: Scene) -> tuple[dict, dict]:
    """(the glTF material object, its derivation record per written field)."""
    doc = engine_mapping(lp)
    g = doc["engines"].get("gltf", {}).get("material", {})
    fields = g.get("fields", {})
    mat = scene.material
    der: dict = {}

    a = _fitted(fields, "diffuse_reflectance") or (
        np.clip(mat.diffuse_albedo, 0.0, 1.0), False,
        "not fitted: no term of the model gives a diffuse reflectance",
        "the scene material's diffuse albedo")
    A = _fitted(fields, "diffuse_transmittance") or (np.zeros(3), True, None, "no transmission fitted")
    sig = _fitted(fields, "attenuation_per_mm")
    if sig is None:
        sig = (np.asarray(mat.sigma_tr, np.float64), False,
               "not fitted: diffusion theory's leading decay exp(-sigma_tr t), sigma_tr = "
               "sqrt(3 sigma_a sigma_t'); unscattered light decays with sigma_t = "
               f"{rounded(mat.sigma_t)} 1/mm", "the scene material's sigma_tr")
    thick = _fitted(fields, "thickness_mm")
    if thick is None:
        _, radius = scene.mesh.bounding_sphere
        thick = (np.asarray(2.0 * radius), False,
                 "not quantified: one thickness for the whole object (a path tracer uses the mesh's)",
                 "the mesh's bounding-sphere diameter")

    # the diffuse split: (1 - f) baseColor reflected, f colour transmitted
    av, Av = np.clip(a[0], 0.0, None), np.clip(A[0], 0.0, None)
    ma, mA = float(av.max()), float(Av.max())
    if mA <= 0.0:
        f, base, col = 0.0, av, np.ones(3)
    elif ma <= 0.0:
        f, base, col = 1.0, av, Av
    else:
        f = mA / (mA + ma)
        base, col = av / (1.0 - f), Av / f
    excess = max(float(base.max()) - 1.0, float(col.max()) - 1.0, 0.0)
    split_exact = excess <= 1e-9
    split_err = {"metric": "largest colour component clipped to 1 (max a + max A > 1: more "
                           "diffuse energy than glTF's split allows)", "value": excess}
    base, col = np.clip(base, 0.0, 1.0), np.clip(col, 0.0, 1.0)
    der["pbrMetallicRoughness.baseColorFactor"] = _rec(
        rounded(base), a[1] and split_exact, f"a / (1 - f); a from {a[3]}",
        a[2] if not a[1] else split_err)
    der["KHR_materials_diffuse_transmission.diffuseTransmissionFactor"] = _rec(
        round(f, 9), True, "max A / (max A + max a)")
    der["KHR_materials_diffuse_transmission.diffuseTransmissionColorFactor"] = _rec(
        rounded(col), A[1] and split_exact, f"A / f; A from {A[3]}",
        A[2] if not A[1] else split_err)

    s = np.maximum(sig[0], 0.0)
    volume = {"thicknessFactor": round(float(mm_to_m(thick[0])), 12)}
    der["KHR_materials_volume.thicknessFactor"] = _rec(volume["thicknessFactor"], thick[1],
                                                       f"{thick[3]}, mm / 1000", thick[2])
    if float(s.max()) > 0.0:
        dist_m = float(mm_to_m(1.0 / s.max()))
        color = np.exp(-s / s.max())
        volume["attenuationDistance"] = round(dist_m, 12)
        volume["attenuationColor"] = rounded(color)
        for k in ("attenuationDistance", "attenuationColor"):
            der[f"KHR_materials_volume.{k}"] = _rec(
                volume[k], sig[1], f"sigma = {rounded(s)} 1/mm from {sig[3]}: distance = "
                "1/max sigma (m), colour = exp(-sigma distance)", sig[2])
    else:
        der["KHR_materials_volume.attenuationDistance"] = _rec(
            "infinite (omitted)", sig[1], f"sigma = 0 from {sig[3]}", sig[2])

    ext = {"KHR_materials_volume": volume,
           "KHR_materials_diffuse_transmission": {
               "diffuseTransmissionFactor": round(f, 9),
               "diffuseTransmissionColorFactor": rounded(col)},
           "KHR_materials_ior": {"ior": float(lp.eta)}}
    der["KHR_materials_ior.ior"] = _rec(float(lp.eta), True, "params eta (the scene boundary's index)")
    if lp.specular:
        rough = float(np.sqrt(lp.roughness))
        der["pbrMetallicRoughness.roughnessFactor"] = _rec(
            rough, True, "sqrt of the boundary's GGX alpha (glTF alpha = roughness^2)")
    else:
        rough = 1.0
        ext["KHR_materials_specular"] = {"specularFactor": 0.0}
        der["KHR_materials_specular.specularFactor"] = _rec(
            0.0, True, "index-matched boundary: the fit has no specular lobe")
    tf = _fitted(fields, "transmission_factor")
    if tf is not None:
        ext["KHR_materials_transmission"] = {"transmissionFactor": round(float(tf[0]), 9)}
        der["KHR_materials_transmission.transmissionFactor"] = _rec(
            ext["KHR_materials_transmission"]["transmissionFactor"], tf[1], tf[3], tf[2])

    material = {
        "name": f"difftrans {lp.name}",
        "pbrMetallicRoughness": {"baseColorFactor": rounded(np.append(base, 1.0)),
                                 "metallicFactor": 0.0, "roughnessFactor": rough},
        "extensions": ext,
        "extras": {"difftrans": {
            "model": lp.name, "scene": scene.name, "scene_hash": scene.hash(),
            "units": "metres (difftrans mm / 1000)", "derivation": der,
            "unmapped_terms": g.get("unmapped_terms", [t.name for t in lp.model.terms]),
            "does_not_map": [m for m in doc["does_not_map"] if "gltf" in m.lower()]}},
    }
    return material, der


def _pad4(b: bytes) -> bytes:
    return b + b"\0" * (-len(b) % 4)


def gltf_files(lp: LoadedParams, scene: Scene) -> dict[str, bytes]:
    """{file name: content} of the export: the glTF JSON and its binary buffer."""
    material, _ = gltf_material(lp, scene)
    mesh = scene.mesh
    # glTF buffers are little-endian
    pos = np.ascontiguousarray(mm_to_m(mesh.vertices), "<f4")
    nrm = np.ascontiguousarray(mesh.normals, "<f4")
    uv = np.ascontiguousarray(np.stack([mesh.uvs[:, 0], 1.0 - mesh.uvs[:, 1]], 1), "<f4")
    idx = np.ascontiguousarray(mesh.faces.reshape(-1), "<u4")
    gltf_name, bin_name = gltf_filenames(lp.name)
    chunks, views, offset = [], [], 0
    for arr, target in ((pos, _ARRAY_BUFFER), (nrm, _ARRAY_BUFFER), (uv, _ARRAY_BUFFER),
                        (idx, _ELEMENT_ARRAY_BUFFER)):
        raw = _pad4(arr.tobytes())
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": arr.nbytes, "target": target})
        chunks.append(raw)
        offset += len(raw)
    n = len(pos)
    accessors = [
        {"bufferView": 0, "componentType": _FLOAT, "count": n, "type": "VEC3",
         "min": pos.min(0).astype(float).tolist(), "max": pos.max(0).astype(float).tolist()},
        {"bufferView": 1, "componentType": _FLOAT, "count": n, "type": "VEC3"},
        {"bufferView": 2, "componentType": _FLOAT, "count": n, "type": "VEC2"},
        {"bufferView": 3, "componentType": _UINT, "count": int(idx.size), "type": "SCALAR"},
    ]
    used = sorted(material["extensions"])
    doc = {
        "asset": {"version": "2.0", "generator": f"difftrans {__version__}"},
        "extensionsUsed": used,
        "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": scene.name}],
        "meshes": [{"name": scene.name, "primitives": [{
            "attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}, "indices": 3,
            "material": 0, "mode": 4}]}],
        "materials": [material],
        "accessors": accessors, "bufferViews": views,
        "buffers": [{"uri": bin_name, "byteLength": offset}],
    }
    text = json.dumps(doc, indent=2) + "\n"
    return {gltf_name: text.encode("utf-8"), bin_name: b"".join(chunks)}
