"""Generate difftrans/data/blob.obj: a smooth head-sized blob with an authored UV atlas.

The study needs one *loaded* mesh whose UVs come from the file (as an artist's asset would), not
from difftrans's own atlas step. This script makes it once (committed output); run it again only
to change the asset:  .venv/bin/python scripts/make_blob_obj.py
"""

import numpy as np
import trimesh

from difftrans.meshes import uv_atlas

m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
d = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
# a peanut/head-like profile: wider top, narrower neck, a nose-like bump at +z
r = 1.0 + 0.25 * d[:, 1] ** 2 - 0.15 * np.exp(-((d[:, 1] + 0.35) ** 2) / 0.02)
r += 0.18 * np.exp(-(((d[:, 0]) ** 2 + (d[:, 1] - 0.05) ** 2) / 0.03)) * (d[:, 2] > 0)
v = d * r[:, None] * np.array([0.8, 1.1, 0.9])
vmap, faces, uvs, _, _ = uv_atlas(v, m.faces, resolution=512, padding=6)
vv = v[vmap]
with open("difftrans/data/blob.obj", "w") as f:
    f.write("# difftrans blob: head-like test asset with an xatlas UV atlas (units: cm)\n")
    for p in vv:
        f.write(f"v {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}\n")
    for t in uvs:
        f.write(f"vt {t[0]:.6f} {t[1]:.6f}\n")
    for a, b, c in faces + 1:
        f.write(f"f {a}/{a} {b}/{b} {c}/{c}\n")
print(len(vv), "vertices", len(faces), "faces")
