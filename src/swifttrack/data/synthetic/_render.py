"""A fast numpy + OpenCV CPU renderer of object assets over a background.

Rendering warps each face's texture patch with the face's plane homography
(``cv2.warpPerspective`` restricted to the face's bounding rectangle) and composites it
through a polygon mask. Back-face culling within an object, painter's algorithm by
depth across faces and objects. Lengths in mm, image coordinates in px.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from swifttrack.data.synthetic._assets import ObjectAsset

_SHIFT = 4  # sub-pixel bits for cv2.fillConvexPoly
_ONE = 1 << _SHIFT


@dataclass
class RenderOutput:
    """One rendered frame and its per-object ground truth.

    Attributes:
        rgb: (H, W, 3) uint8 RGB image.
        bbox_obj: (N, 4) int64 xywh box of the full silhouette (unclipped, BOP's
            ``calc_2d_bbox``: w = x_max - x_min), px.
        bbox_visib: (N, 4) int64 xywh box of the visible pixels, -1s if none.
        px_count_all: (N,) int64 silhouette pixels, counting those outside the image.
        px_count_visib: (N,) int64 visible pixels inside the image.
    """

    rgb: np.ndarray
    bbox_obj: np.ndarray
    bbox_visib: np.ndarray
    px_count_all: np.ndarray
    px_count_visib: np.ndarray


def _project_faces(
    a: ObjectAsset,
    R: np.ndarray,
    t: np.ndarray,
    K: np.ndarray,
    light_c: np.ndarray,
    gain: float,
    ambient: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Projects an object and picks its front faces.

    Args:
        a: The asset.
        R: (3, 3) rotation, model to camera.
        t: (3,) translation, mm.
        K: (3, 3) intrinsics, px.
        light_c: (3,) unit direction towards the light, camera frame.
        gain: Global brightness factor.
        ambient: Ambient shading term.

    Returns:
        ``(uv, front, shade)``: (M, 2) projected vertices, px; (Ff,) front faces, far to
        near (drawing order); (Fc,) shading factor per face.
    """
    X = a.vertices_mm @ R.T + t  # (M, 3) camera frame, mm
    if X[:, 2].min() < 10.0:
        raise ValueError(f"Object {a.obj.name} reaches behind the camera: {X[:, 2].min()=:.1f} mm.")
    x = X @ K.T
    uv = x[:, :2] / x[:, 2:]
    n_c = a.face_normal @ R.T
    c_c = a.face_centre @ R.T + t
    front = np.flatnonzero(np.einsum("ij,ij->i", n_c, c_c) < 0)
    front = front[np.argsort(-np.linalg.norm(c_c[front], axis=1), kind="stable")]
    diffuse = 1.0 - ambient + 0.15
    shade = gain * (ambient + diffuse * np.clip(n_c @ light_c, 0.0, None))
    return uv, front, shade


def _rasterise(
    uv: np.ndarray, polys: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """Rasterises faces, each in its own window, never clipped to the image.

    The silhouette is the union of these very face masks, and the image is painted
    through crops of them, so an object's visible pixels are a subset of its
    silhouette by construction.

    Args:
        uv: (M, 2) projected vertices, px.
        polys: Per face, (k,) vertex indices of a convex polygon.

    Returns:
        ``(lo, sil, faces)``: (2,) int64 top-left (x, y) of the silhouette window, px;
        (h, w) uint8 silhouette (0/1); per face ``(top-left (2,), (hf, wf) uint8 mask)``.
    """
    uv16 = np.round(uv * _ONE).astype(np.int64)
    faces = []
    for p in polys:
        lo = np.floor(uv[p].min(0)).astype(np.int64) - 1
        hi = np.ceil(uv[p].max(0)).astype(np.int64) + 2
        mask = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        cv2.fillConvexPoly(mask, (uv16[p] - lo * _ONE).astype(np.int32), 1, cv2.LINE_8, _SHIFT)
        faces.append((lo, mask))
    lo = np.min([f_lo for f_lo, _ in faces], axis=0)
    hi = np.max([f_lo + m.shape[::-1] for f_lo, m in faces], axis=0)
    sil = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
    for f_lo, m in faces:
        x, y = f_lo - lo
        view = sil[y : y + m.shape[0], x : x + m.shape[1]]
        np.bitwise_or(view, m, out=view)
    return lo, sil, faces


def _paint_face(
    img: np.ndarray,
    ids: np.ndarray,
    a: ObjectAsset,
    f: int,
    f_lo: np.ndarray,
    mask: np.ndarray,
    uv: np.ndarray,
    shade: float,
    label: int,
) -> None:
    """Warps face ``f``'s texture into ``img`` and ``label`` into ``ids`` through its mask.

    Args:
        img: (H, W, 3) uint8 image, painted in place.
        ids: (H, W) uint8 object labels, painted in place.
        a: The asset.
        f: Face index.
        f_lo: (2,) top-left (x, y) of ``mask``, px (may lie outside the image).
        mask: (hf, wf) uint8 face mask from :func:`_rasterise`.
        uv: (M, 2) projected vertices, px.
        shade: Brightness factor of the face.
        label: Value written to ``ids``.
    """
    H, W = ids.shape
    x0, y0 = max(int(f_lo[0]), 0), max(int(f_lo[1]), 0)
    x1, y1 = min(int(f_lo[0]) + mask.shape[1], W), min(int(f_lo[1]) + mask.shape[0], H)
    if x1 <= x0 or y1 <= y0:
        return
    m = mask[y0 - f_lo[1] : y1 - f_lo[1], x0 - f_lo[0] : x1 - f_lo[0]].view(bool)
    Hm = cv2.getPerspectiveTransform(
        a.face_src[f], (uv[a.face_anchor[f]] - (x0, y0)).astype(np.float32)
    )
    warp = cv2.warpPerspective(
        a.textures[a.face_tex[f]],
        Hm,
        (x1 - x0, y1 - y0),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
    )
    warp = cv2.convertScaleAbs(warp, alpha=shade)
    np.copyto(img[y0:y1, x0:x1], warp, where=m[..., None])
    np.copyto(ids[y0:y1, x0:x1], np.uint8(label), where=m)


def render_frame(
    background: np.ndarray,
    assets: list[ObjectAsset],
    R_m2c: np.ndarray,
    t_m2c: np.ndarray,
    K: np.ndarray,
    light_c: np.ndarray,
    gain: float = 1.0,
    ambient: float = 0.45,
) -> RenderOutput:
    """Renders objects over a background image.

    Args:
        background: (H, W, 3) uint8 RGB background (already warped for this frame).
        assets: N object assets.
        R_m2c: (N, 3, 3) rotations, model to camera.
        t_m2c: (N, 3) translations, mm. Objects must lie in front of the camera.
        K: (3, 3) intrinsics, px.
        light_c: (3,) unit direction towards the light, camera frame.
        gain: Global brightness factor.
        ambient: Ambient shading term; diffuse = 1 - ambient + 0.15.

    Returns:
        The image and per-object boxes / pixel counts, in the order of ``assets``.
    """
    img = background.copy()
    H, W = img.shape[:2]
    ids = np.zeros((H, W), np.uint8)
    N = len(assets)
    bbox_obj = np.zeros((N, 4), np.int64)
    px_all = np.zeros(N, np.int64)
    order = np.argsort(-np.asarray(t_m2c)[:, 2], kind="stable")  # far to near
    clip_rects = np.zeros((N, 4), np.int64)
    for k in order:
        a = assets[k]
        uv, front, shade = _project_faces(a, R_m2c[k], t_m2c[k], K, light_c, gain, ambient)
        # Full silhouette (bbox_obj, px_count_all), possibly beyond the image.
        lo, sil, faces = _rasterise(uv, [a.face_poly[f] for f in front])
        bx, by, bw, bh = cv2.boundingRect(sil)
        bbox_obj[k] = (bx + lo[0], by + lo[1], bw - 1, bh - 1)
        px_all[k] = cv2.countNonZero(sil)
        hi = lo + sil.shape[::-1]
        clip_rects[k] = (max(lo[0], 0), max(lo[1], 0), min(hi[0], W), min(hi[1], H))
        for f, (f_lo, mask) in zip(front, faces, strict=True):
            _paint_face(img, ids, a, f, f_lo, mask, uv, float(shade[f]), k + 1)
    bbox_visib = np.full((N, 4), -1, np.int64)
    px_vis = np.zeros(N, np.int64)
    for k in range(N):
        x0, y0, x1, y1 = clip_rects[k]
        if x1 <= x0 or y1 <= y0:
            continue
        m = (ids[y0:y1, x0:x1] == k + 1).view(np.uint8)
        px_vis[k] = cv2.countNonZero(m)
        if px_vis[k]:
            bx, by, bw, bh = cv2.boundingRect(m)
            bbox_visib[k] = (bx + x0, by + y0, bw - 1, bh - 1)
    return RenderOutput(img, bbox_obj, bbox_visib, px_all, px_vis)


def background_homography(
    R_w2c: np.ndarray,
    t_w2c: np.ndarray,
    K: np.ndarray,
    origin_w: np.ndarray,
    du_w: np.ndarray,
    dv_w: np.ndarray,
) -> np.ndarray:
    """Homography from background-texture px to image px for a textured world plane.

    Args:
        R_w2c: (3, 3) world-to-camera rotation.
        t_w2c: (3,) world-to-camera translation, mm.
        K: (3, 3) intrinsics, px.
        origin_w: (3,) world point of texture pixel (0, 0), mm.
        du_w: (3,) world step of one texture px along x, mm.
        dv_w: (3,) world step of one texture px along y, mm.

    Returns:
        (3, 3) homography for ``cv2.warpPerspective``.
    """
    M = np.stack([R_w2c @ du_w, R_w2c @ dv_w, R_w2c @ origin_w + t_w2c], axis=1)
    Hm = K @ M
    return Hm / Hm[2, 2]
