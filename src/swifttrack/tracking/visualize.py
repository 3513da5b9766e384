"""Drawings in the style of thesis Figs. 4.9-4.11: ground truth 2D box green and 3D box
(the projected model box, 12 edges) light blue; predictions red and pink. A strip says so in
a legend bar under its tiles, and each tile names its frame and whether the estimator fed it.
Images are RGB uint8 here; BGR only at the cv2 file boundary.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import cv2
import numpy as np
import torch

from swifttrack import geometry as G
from swifttrack.data.bop import BopScene, ObjectModel
from swifttrack.tracking.errors import ground_truth
from swifttrack.tracking.tracker import TrackState, VideoTrack

# RGB colours.
GT_BOX = (0, 200, 0)  # green
GT_3D = (135, 206, 250)  # light (sky) blue
PRED_BOX = (230, 0, 0)  # red
PRED_3D = (255, 105, 180)  # pink

#: The strip's legend, left to right: (colour, label).
LEGEND: tuple[tuple[tuple[int, int, int], str], ...] = (
    (GT_BOX, "ground truth 2D box"),
    (GT_3D, "ground truth 3D box"),
    (PRED_BOX, "prediction 2D box"),
    (PRED_3D, "prediction 3D box"),
)
LEGEND_H = 28  # px, height of the legend bar under a strip
_FONT = cv2.FONT_HERSHEY_SIMPLEX

# The 12 edges of a box whose 8 corners are indexed by 3 bits: corners differing in one bit.
BOX_EDGES: tuple[tuple[int, int], ...] = tuple(
    (i, j) for i, j in itertools.combinations(range(8), 2) if bin(i ^ j).count("1") == 1
)


def _pt(p) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def draw_box_3d(img: np.ndarray, uv: np.ndarray, color, thickness: int = 1) -> None:
    """Draw the 12 edges of a projected model box (uv: (8, 2) px) in place."""
    if not np.isfinite(uv).all() or np.abs(uv).max() > 1e5:
        return
    for i, j in BOX_EDGES:
        cv2.line(img, _pt(uv[i]), _pt(uv[j]), color, thickness, cv2.LINE_AA)


def draw_box_2d(img: np.ndarray, xyxy: np.ndarray, color, thickness: int = 1) -> None:
    """Draw an axis-aligned box (xyxy px) in place."""
    if not np.isfinite(xyxy).all() or np.abs(xyxy).max() > 1e5:
        return
    cv2.rectangle(img, _pt(xyxy[:2]), _pt(xyxy[2:]), color, thickness, cv2.LINE_AA)


def _project(model: ObjectModel, R: np.ndarray, t: np.ndarray, K: np.ndarray) -> np.ndarray:
    uv = G.project_points(
        torch.as_tensor(model.corners_mm, dtype=torch.float64),
        torch.as_tensor(R, dtype=torch.float64).reshape(1, 3, 3),
        torch.as_tensor(t, dtype=torch.float64).reshape(1, 3),
        torch.as_tensor(K, dtype=torch.float64).reshape(1, 3, 3),
    )
    return uv[0].numpy()  # (8, 2)


def draw_frame(
    rgb: np.ndarray,
    scene: BopScene,
    frame: int,
    state: TrackState | None,
    models: dict[int, ObjectModel],
    obj_ids: set[int] | None = None,
    thickness: int = 2,
) -> np.ndarray:
    """Annotate one frame: ground truth (green / light blue) and the tracked objects
    (red / pink; lost objects are not drawn).

    Args:
        rgb: (H, W, 3) uint8.
        state: the tracker's state of this frame (None = ground truth only).
        obj_ids: draw only these objects (None = every tracked one).

    Returns:
        an annotated copy.
    """
    img = np.ascontiguousarray(rgb).copy()
    K = scene.K[frame]
    tracked = set() if state is None else {int(o) for o in state.obj_id}
    for obj, i in ground_truth(scene, frame, models).items():
        if (obj_ids is not None and obj not in obj_ids) or (obj_ids is None and obj not in tracked):
            continue
        draw_box_3d(img, _project(models[obj], scene.R_m2c[i], scene.t_m2c[i], K), GT_3D, thickness)
        draw_box_2d(
            img, G.xywh_to_xyxy(torch.as_tensor(scene.bbox_obj[i])).numpy(), GT_BOX, thickness
        )
    if state is not None:
        for j, obj in enumerate(state.obj_id):
            if bool(state.lost[j]) or (obj_ids is not None and int(obj) not in obj_ids):
                continue
            uv = _project(models[int(obj)], state.R_m2c[j].numpy(), state.t_m2c[j].numpy(), K)
            draw_box_3d(img, uv, PRED_3D, thickness)
            draw_box_2d(img, G.cxcywh_to_xyxy(state.box_cxcywh[j]).numpy(), PRED_BOX, thickness)
    return img


def strip_labels(track: VideoTrack, frames: list[int]) -> list[str]:
    """Tile captions of a strip: each frame's number and what fed the tracker there.

    Args:
        track: the tracker's record of the video (its ``sources`` say ``"estimator"`` on
            update frames, ``"tracker"`` on propagated ones, ``"fallback"`` where the
            tracker fell back on the estimator).
        frames: the strip's frame indices, in tile order.

    Returns:
        e.g. ``["frame 0: estimator", "frame 1: propagated", ...]``.
    """
    source = dict(zip(track.frames, track.sources, strict=True))
    what = {"estimator": "estimator", "tracker": "propagated", "fallback": "estimator (fell back)"}
    return [f"frame {f}: {what[source[f]]}" for f in frames]


def _caption(tile: np.ndarray, text: str) -> None:
    """Write ``text`` on a dark band at the tile's top left, in place."""
    (w, h), base = cv2.getTextSize(text, _FONT, 0.5, 1)
    cv2.rectangle(tile, (0, 0), (w + 8, h + base + 6), (0, 0, 0), cv2.FILLED)
    cv2.putText(tile, text, (4, h + 3), _FONT, 0.5, (255, 255, 255), 1, cv2.LINE_AA)


def legend_bar(width: int) -> np.ndarray:
    """The colour key of :data:`LEGEND` on a white bar.

    Returns:
        (LEGEND_H, width, 3) uint8.
    """
    bar = np.full((LEGEND_H, width, 3), 255, np.uint8)
    x = 8
    for colour, label in LEGEND:
        cv2.line(bar, (x, LEGEND_H // 2), (x + 22, LEGEND_H // 2), colour, 3, cv2.LINE_AA)
        cv2.putText(bar, label, (x + 28, LEGEND_H // 2 + 5), _FONT, 0.45, (0, 0, 0), 1,
                    cv2.LINE_AA)  # fmt: skip
        x += 36 + cv2.getTextSize(label, _FONT, 0.45, 1)[0][0]
    return bar


def strip_image(
    tiles: list[np.ndarray],
    cols: int = 4,
    scale: float = 0.5,
    labels: list[str] | None = None,
    legend: bool = True,
) -> np.ndarray:
    """Tile frames left to right, top to bottom (8 frames: 2 rows of 4, as Figs. 4.9-4.11).

    Args:
        tiles: (H, W, 3) uint8 frames of one size.
        scale: each tile resized by this factor.
        labels: one caption per tile, written at its top left after resizing (e.g.
            :func:`strip_labels`); None = no captions.
        legend: add :func:`legend_bar` (the box colours) under the tiles.

    Returns:
        (rows * round(H * scale) + LEGEND_H if legend else 0, cols * round(W * scale), 3)
        uint8 (missing tiles black).

    Raises:
        ValueError: no tiles, or ``labels`` of another length than ``tiles``.
    """
    if not tiles:
        raise ValueError("strip_image needs at least one frame.")
    if labels is not None and len(labels) != len(tiles):
        raise ValueError(f"strip_image: {len(labels)} labels for {len(tiles)} tiles.")
    H, W = tiles[0].shape[:2]
    h, w = int(round(H * scale)), int(round(W * scale))
    rows = -(-len(tiles) // cols)
    out = np.zeros((rows * h, cols * w, 3), np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, cols)
        tile = cv2.resize(t, (w, h), interpolation=cv2.INTER_AREA)
        if labels is not None:
            _caption(tile, labels[k])
        out[r * h : (r + 1) * h, c * w : (c + 1) * w] = tile
    return np.concatenate([out, legend_bar(cols * w)]) if legend else out


def write_png(path: Path, rgb: np.ndarray) -> Path:
    """Write an RGB image as PNG."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: cv2 could not write the PNG.")
    return path


class VideoWriter:
    """MP4 writer (cv2, 'mp4v'), opened on the first frame."""

    def __init__(self, path: Path, fps: float = 30.0) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        self._w: cv2.VideoWriter | None = None

    def write(self, rgb: np.ndarray) -> None:
        if self._w is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            h, w = rgb.shape[:2]
            self._w = cv2.VideoWriter(
                str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h)
            )
            if not self._w.isOpened():
                raise OSError(f"{self.path}: cv2.VideoWriter could not open an 'mp4v' MP4.")
        self._w.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))

    def close(self) -> None:
        if self._w is not None:
            self._w.release()
            self._w = None
