"""The YCB-Video objects as textured primitives: renderable faces and the PLY mesh.

Each YCB-Video object is approximated by 1-3 axis-aligned parts (boxes, or N-gon prisms
standing in for cylinders) whose union fills the real object's model box, centred at
the box centre like BOP models (min = -size/2). Every planar face carries a texture
patch (:mod:`~swifttrack.data.synthetic._textures`); the dense mesh written as the
object's PLY is coloured from the same textures. Lengths in mm, texture coordinates in px.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from swifttrack.data.bop import PlyMesh
from swifttrack.data.synthetic._textures import _palette, make_texture
from swifttrack.data.ycbv import YcbvObject, ycbv_object

#: Sides of the N-gon prisms standing in for cylinders (a multiple of 4 keeps the box exact).
PRISM_SIDES = 16
#: Texture resolution, px per mm of surface.
TEXTURE_PX_PER_MM = 2.0
#: Mesh vertex spacing for the PLY models, mm.
MESH_STEP_MM = 8.0
_PAD = 2  # replicated border of face textures, px

# Part specs: (kind, axis, lo_frac (3,), hi_frac (3,)) in fractions of the model box.
# kind "box" or "cyl" (prism whose axis is ``axis``; radii from the other two extents).
_FULL = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
_PARTS: dict[str, list[tuple[str, int, tuple, tuple]]] = {
    "002_master_chef_can": [("cyl", 2, *_FULL)],
    "005_tomato_soup_can": [("cyl", 2, *_FULL)],
    "006_mustard_bottle": [
        ("cyl", 2, (0.0, 0.0, 0.0), (1.0, 1.0, 0.78)),
        ("cyl", 2, (0.32, 0.25, 0.76), (0.68, 0.75, 1.0)),
    ],
    "007_tuna_fish_can": [("cyl", 2, *_FULL)],
    "011_banana": [
        ("box", 0, (0.0, 0.0, 0.0), (0.45, 0.42, 1.0)),
        ("box", 0, (0.3, 0.38, 0.1), (0.72, 0.72, 0.9)),
        ("box", 0, (0.62, 0.68, 0.0), (1.0, 1.0, 1.0)),
    ],
    "019_pitcher_base": [
        ("cyl", 2, (0.0, 0.0, 0.0), (0.8, 1.0, 1.0)),
        ("box", 0, (0.78, 0.42, 0.2), (1.0, 0.58, 0.8)),
    ],
    "021_bleach_cleanser": [
        ("cyl", 2, (0.0, 0.0, 0.0), (1.0, 1.0, 0.8)),
        ("cyl", 2, (0.15, 0.3, 0.78), (0.5, 0.7, 1.0)),
    ],
    "024_bowl": [("cyl", 2, *_FULL)],
    "025_mug": [
        ("cyl", 2, (0.0, 0.0, 0.0), (0.8, 1.0, 1.0)),
        ("box", 0, (0.78, 0.4, 0.2), (1.0, 0.6, 0.8)),
    ],
    "035_power_drill": [
        ("box", 0, (0.0, 0.55, 0.0), (1.0, 1.0, 1.0)),
        ("box", 0, (0.15, 0.0, 0.1), (0.45, 0.57, 0.9)),
    ],
    "037_scissors": [
        ("box", 0, (0.0, 0.0, 0.0), (1.0, 0.36, 1.0)),
        ("box", 0, (0.3, 0.34, 0.15), (0.7, 1.0, 0.85)),
    ],
    "040_large_marker": [("cyl", 1, *_FULL)],
    "051_large_clamp": [
        ("box", 0, (0.0, 0.0, 0.0), (1.0, 0.3, 1.0)),
        ("box", 0, (0.0, 0.28, 0.05), (0.35, 1.0, 0.95)),
        ("box", 0, (0.65, 0.28, 0.05), (1.0, 0.8, 0.95)),
    ],
    "052_extra_large_clamp": [
        ("box", 0, (0.0, 0.0, 0.0), (1.0, 0.3, 1.0)),
        ("box", 0, (0.0, 0.28, 0.05), (0.3, 1.0, 0.95)),
        ("box", 0, (0.7, 0.28, 0.05), (1.0, 0.8, 0.95)),
    ],
}


@dataclass
class ObjectAsset:
    """Renderable geometry + textures of one object, and its dense PLY mesh.

    Attributes:
        obj: The YCB-Video object.
        vertices_mm: (M, 3) float64 polygon and texture-anchor vertices, model frame, mm.
        face_poly: Per face, (k,) int indices into ``vertices_mm`` (convex, planar).
        face_anchor: (Fc, 4) int indices of the 4 vertices mapped to ``face_src`` corners.
        face_src: (Fc, 4, 2) float32 texture coordinates of the anchors, px.
        face_tex: (Fc,) int texture index of each face.
        face_normal: (Fc, 3) float64 outward unit normals, model frame.
        face_centre: (Fc, 3) float64 face centroids, model frame, mm.
        textures: Texture images, (h, w, 3) uint8 RGB, padded by 2 replicated px
            (``face_src`` includes the offset).
        mesh: Dense triangulated mesh (vertices mm, faces, vertex colours) for the PLY.
    """

    obj: YcbvObject
    vertices_mm: np.ndarray
    face_poly: list[np.ndarray]
    face_anchor: np.ndarray
    face_src: np.ndarray
    face_tex: np.ndarray
    face_normal: np.ndarray
    face_centre: np.ndarray
    textures: list[np.ndarray]
    mesh: PlyMesh


class _Builder:
    """Accumulates faces, textures and the dense mesh of one object."""

    def __init__(self, rng: np.random.Generator, palette: np.ndarray) -> None:
        self.rng = rng
        self.palette = palette
        self.verts: list[np.ndarray] = []
        self.n_verts = 0
        self.polys: list[np.ndarray] = []
        self.anchors: list[np.ndarray] = []
        self.srcs: list[np.ndarray] = []
        self.texs: list[int] = []
        self.normals: list[np.ndarray] = []
        self.textures: list[np.ndarray] = []
        self.mesh_v: list[np.ndarray] = []
        self.mesh_c: list[np.ndarray] = []
        self.mesh_f: list[np.ndarray] = []
        self.mesh_n = 0

    def _add_verts(self, v: np.ndarray) -> np.ndarray:
        self.verts.append(np.asarray(v, np.float64))
        idx = np.arange(self.n_verts, self.n_verts + len(v))
        self.n_verts += len(v)
        return idx

    def texture(self, w_mm: float, h_mm: float) -> int:
        w = int(np.clip(round(w_mm * TEXTURE_PX_PER_MM), 8, 720))
        h = int(np.clip(round(h_mm * TEXTURE_PX_PER_MM), 8, 720))
        self.textures.append(make_texture(self.rng, h, w, self.palette))
        return len(self.textures) - 1

    def face(
        self, poly: np.ndarray, anchor: np.ndarray, src: np.ndarray, tex: int, outward: np.ndarray
    ):
        """Adds a face: polygon (k, 3), anchors (4, 3) <-> src (4, 2) texture px.

        The normal is the polygon's own (Newell's method), turned to the side of
        ``outward`` (3,): culling then follows the geometry that is drawn and meshed (a
        radial hint is not normal to the sides of an elliptic prism).
        """
        self.polys.append(self._add_verts(poly))
        self.anchors.append(self._add_verts(anchor))
        self.srcs.append(np.asarray(src, np.float32))
        self.texs.append(tex)
        n = np.cross(poly, np.roll(poly, -1, axis=0)).sum(0)  # (3,) twice the area vector
        self.normals.append(np.copysign(1.0, n @ outward) * n / np.linalg.norm(n))

    def mesh_grid(self, corners: np.ndarray, src: np.ndarray, tex: int) -> None:
        """Dense triangulated grid over a planar quad (4, 3), coloured from its texture."""
        c0, c1, c2, c3 = corners
        nu = max(1, int(np.ceil(np.linalg.norm(c1 - c0) / MESH_STEP_MM)))
        nv = max(1, int(np.ceil(np.linalg.norm(c3 - c0) / MESH_STEP_MM)))
        a, b = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
        a, b = a.ravel()[:, None], b.ravel()[:, None]
        p = (1 - a) * (1 - b) * c0 + a * (1 - b) * c1 + a * b * c2 + (1 - a) * b * c3
        s0, s1, s2, s3 = src.astype(np.float64)
        st = (1 - a) * (1 - b) * s0 + a * (1 - b) * s1 + a * b * s2 + (1 - a) * b * s3
        self._mesh_add(p, st, tex, nu, nv)

    def mesh_disc(
        self, centre: np.ndarray, ring: np.ndarray, anchor: np.ndarray, src: np.ndarray, tex: int
    ):
        """Dense triangulated cap: concentric copies of the polygon ``ring`` (k, 3)."""
        k = len(ring)
        radius = np.linalg.norm(ring - centre, axis=1).max()
        nr = max(1, int(np.ceil(radius / MESH_STEP_MM)))
        pts = [centre[None]]
        for r in range(1, nr + 1):
            pts.append(centre + (ring - centre) * (r / nr))
        p = np.concatenate(pts)
        # Texture coordinates: affine from the anchor rectangle (a0 -> s0, a1 -> s1, a3 -> s3).
        a0, a1, _, a3 = anchor
        eu, ev = a1 - a0, a3 - a0
        u = (p - a0) @ eu / (eu @ eu)
        v = (p - a0) @ ev / (ev @ ev)
        st = src[0] + u[:, None] * (src[1] - src[0]) + v[:, None] * (src[3] - src[0])
        tris = [[0, 1 + i, 1 + (i + 1) % k] for i in range(k)]
        for r in range(1, nr):
            o0, o1 = 1 + (r - 1) * k, 1 + r * k
            for i in range(k):
                j = (i + 1) % k
                tris += [[o0 + i, o1 + i, o1 + j], [o0 + i, o1 + j, o0 + j]]
        self._mesh_add(p, st, tex, tris=np.array(tris))

    def _mesh_add(self, p, st, tex, nu=0, nv=0, tris=None) -> None:
        img = self.textures[tex]
        x = np.clip(np.round(st[:, 0]).astype(int), 0, img.shape[1] - 1)
        y = np.clip(np.round(st[:, 1]).astype(int), 0, img.shape[0] - 1)
        if tris is None:
            i = np.arange(nv)[:, None] * (nu + 1) + np.arange(nu)[None]
            i = i.ravel()
            tris = np.concatenate(
                [np.stack([i, i + 1, i + nu + 2], 1), np.stack([i, i + nu + 2, i + nu + 1], 1)]
            )
        self.mesh_v.append(p)
        self.mesh_c.append(img[y, x])
        self.mesh_f.append(tris + self.mesh_n)
        self.mesh_n += len(p)

    def box(self, lo: np.ndarray, hi: np.ndarray) -> None:
        c, h = (lo + hi) / 2, (hi - lo) / 2
        for a in range(3):
            u_ax, v_ax = (a + 1) % 3, (a + 2) % 3
            for sgn in (-1.0, 1.0):
                n = np.zeros(3)
                n[a] = sgn
                eu, ev = np.eye(3)[u_ax] * h[u_ax], np.eye(3)[v_ax] * h[v_ax] * sgn
                fc = c + n * h[a]
                quad = np.stack([fc - eu - ev, fc + eu - ev, fc + eu + ev, fc - eu + ev])
                tex = self.texture(2 * h[u_ax], 2 * h[v_ax])
                th, tw = self.textures[tex].shape[:2]
                src = np.array([[0, 0], [tw - 1, 0], [tw - 1, th - 1], [0, th - 1]], np.float32)
                self.face(quad, quad, src, tex, n)
                self.mesh_grid(quad, src, tex)

    def prism(self, lo: np.ndarray, hi: np.ndarray, axis: int) -> None:
        u_ax, v_ax = (axis + 1) % 3, (axis + 2) % 3
        c, h = (lo + hi) / 2, (hi - lo) / 2
        eu, ev, ea = np.eye(3)[u_ax], np.eye(3)[v_ax], np.eye(3)[axis]
        th = 2 * np.pi * np.arange(PRISM_SIDES) / PRISM_SIDES
        ring = np.cos(th)[:, None] * eu * h[u_ax] + np.sin(th)[:, None] * ev * h[v_ax]  # (S, 3)
        bot, top = c - ea * h[axis] + ring, c + ea * h[axis] + ring
        perim = np.linalg.norm(np.roll(ring, -1, 0) - ring, axis=1).sum()
        wrap = self.texture(perim, 2 * h[axis])
        tht, twt = self.textures[wrap].shape[:2]
        for k in range(PRISM_SIDES):
            j = (k + 1) % PRISM_SIDES
            quad = np.stack([bot[k], bot[j], top[j], top[k]])
            x0, x1 = (twt - 1) * k / PRISM_SIDES, (twt - 1) * (k + 1) / PRISM_SIDES
            src = np.array([[x0, tht - 1], [x1, tht - 1], [x1, 0], [x0, 0]], np.float32)
            mid = (ring[k] + ring[j]) / 2
            self.face(quad, quad, src, wrap, mid / np.linalg.norm(mid))
            self.mesh_grid(quad, src, wrap)
        for sgn, cap in ((-1.0, bot), (1.0, top)):
            cc = c + sgn * ea * h[axis]
            du, dv = eu * h[u_ax], ev * h[v_ax]
            anchor = np.stack([cc - du - dv, cc + du - dv, cc + du + dv, cc - du + dv])
            tex = self.texture(2 * h[u_ax], 2 * h[v_ax])
            tth, ttw = self.textures[tex].shape[:2]
            src = np.array([[0, 0], [ttw - 1, 0], [ttw - 1, tth - 1], [0, tth - 1]], np.float32)
            self.face(cap, anchor, src, tex, sgn * ea)
            self.mesh_disc(cc, cap, anchor, src, tex)


def _parts_for(obj: YcbvObject) -> list[tuple[str, int, tuple, tuple]]:
    if obj.name in _PARTS:
        return _PARTS[obj.name]
    return [("box", 0, *_FULL)]


@functools.cache
def build_asset(obj_id: int) -> ObjectAsset:
    """Builds (once per process) the textured primitive of a YCB-Video object.

    Deterministic from ``obj_id``: the same textures and mesh in every process.

    Args:
        obj_id: YCB-Video obj_id, 1..21.

    Returns:
        The asset (treat as read-only; it is cached).
    """
    obj = ycbv_object(int(obj_id))
    rng = np.random.default_rng(np.random.SeedSequence([7919, int(obj_id)]))
    b = _Builder(rng, _palette(rng, 5))
    size = np.asarray(obj.size_mm, dtype=np.float64)
    for kind, axis, lo_f, hi_f in _parts_for(obj):
        lo = -size / 2 + np.asarray(lo_f) * size
        hi = -size / 2 + np.asarray(hi_f) * size
        if kind == "box":
            b.box(lo, hi)
        else:
            b.prism(lo, hi, axis)
    verts = np.concatenate(b.verts)
    mv = np.concatenate(b.mesh_v)
    # Merge duplicated mesh vertices on shared edges (keeps the PLY a clean point set).
    key = np.round(mv, 4)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    mesh = PlyMesh(
        vertices_mm=mv[first[order]].astype(np.float32),
        faces=remap[inverse.ravel()][np.concatenate(b.mesh_f)].astype(np.int32),
        colors=np.concatenate(b.mesh_c)[first[order]].astype(np.uint8),
    )
    return ObjectAsset(
        obj=obj,
        vertices_mm=verts,
        face_poly=b.polys,
        face_anchor=np.stack(b.anchors),
        # Textures padded by _PAD replicated px: warps can use the fast constant border.
        face_src=np.stack(b.srcs) + _PAD,
        face_tex=np.asarray(b.texs),
        face_normal=np.stack(b.normals),
        face_centre=np.stack([verts[p].mean(0) for p in b.polys]),
        textures=[cv2.copyMakeBorder(t, *(4 * [_PAD]), cv2.BORDER_REPLICATE) for t in b.textures],
        mesh=mesh,
    )
