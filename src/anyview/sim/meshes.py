"""Lighter visual meshes for CPU rendering.

robosuite's Panda and its pedestal carry ~170k triangles of purely visual mesh; on a CPU
rasteriser (Mesa llvmpipe) drawing them is most of a frame's cost, yet at 64-128 px a
triangle covers far less than a pixel. Before the model is compiled we swap each heavy,
untextured, visual-only mesh for a quadric-decimated copy. Collision meshes and therefore
the physics are untouched. Decimated files are cached on disk, keyed by the source file's
content and the face budget.
"""

from __future__ import annotations

import hashlib
import os
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

CACHE_VERSION = "2"


def cache_dir() -> Path:
    root = os.environ.get("ANYVIEW_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "anyview")
    return Path(root) / "meshes"


def load_mesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices [N,3] and triangles [M,3] of an STL (binary or ASCII) or OBJ file."""
    data = Path(path).read_bytes()
    if path.lower().endswith(".obj"):
        verts, faces = _load_obj(data.decode("utf-8", "replace"))
        tris = verts[faces.reshape(-1)]
    elif data[:5] == b"solid" and b"facet" in data[:512]:
        tris = np.array([list(map(float, line.split()[1:4])) for line in data.decode().splitlines() if line.strip().startswith("vertex")])
    else:
        n = struct.unpack("<I", data[80:84])[0]
        rec = np.frombuffer(data, dtype=np.dtype([("n", "<3f4"), ("v", "<9f4"), ("a", "<u2")]), count=n, offset=84)
        tris = rec["v"].reshape(-1, 3).astype(np.float64)
    # Exported meshes are often triangle soups (every face its own corners); weld shared
    # corners so the simplifier sees one connected surface instead of loose triangles.
    verts, inverse = np.unique(np.round(tris, 7), axis=0, return_inverse=True)
    return verts, inverse.reshape(-1, 3)


def _load_obj(text: str) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = [], []
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return np.asarray(verts, dtype=np.float64), np.asarray(faces, dtype=np.int64).reshape(-1, 3)


def _write_obj(path: Path, verts: np.ndarray, faces: np.ndarray) -> None:
    lines = [f"v {x:.7g} {y:.7g} {z:.7g}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)  # concurrent workers may race; each writes the same bytes


def decimated_file(src: str, max_faces: int) -> str | None:
    """Path of a copy of ``src`` with at most ~``max_faces`` triangles, or None if it is light."""
    import fast_simplification

    st = os.stat(src)
    key = f"{os.path.abspath(src)}:{st.st_size}:{st.st_mtime_ns}:{max_faces}:{CACHE_VERSION}"
    base = cache_dir() / f"{Path(src).stem}-{hashlib.sha1(key.encode()).hexdigest()[:16]}"
    out, light = base.with_suffix(".obj"), base.with_suffix(".light")
    if out.exists():
        return str(out)
    if light.exists():
        return None
    verts, faces = load_mesh(src)
    out.parent.mkdir(parents=True, exist_ok=True)
    if len(faces) <= max_faces:
        light.touch()
        return None
    v2, f2 = fast_simplification.simplify(verts.astype(np.float32), faces.astype(np.int64), target_reduction=1.0 - max_faces / len(faces))
    if len(f2) < 4:
        return None
    _write_obj(out, np.asarray(v2, dtype=np.float64), np.asarray(f2))
    return str(out)


def decimate_visual_meshes(xml: str, max_faces: int = 2000) -> str:
    """Rewrite an MJCF string so heavy visual-only meshes point at decimated copies."""
    root = ET.fromstring(xml)
    textured = {m.get("name") for m in root.iter("material") if m.get("texture")}
    visual_only: dict[str, bool] = {}
    for g in root.iter("geom"):
        mesh = g.get("mesh")
        if mesh is None:
            continue
        visual = g.get("contype") == "0" and g.get("conaffinity") == "0" and g.get("material") not in textured
        visual_only[mesh] = visual_only.get(mesh, True) and visual
    changed = False
    for m in root.iter("mesh"):
        src = m.get("file")
        if not src or not visual_only.get(m.get("name"), False) or not os.path.exists(src):
            continue
        new = decimated_file(src, max_faces)
        if new:
            m.set("file", new)
            changed = True
    return ET.tostring(root, encoding="unicode") if changed else xml
