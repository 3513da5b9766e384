"""Procedural textures: the objects' face textures and the scenes' background plane."""

from __future__ import annotations

import cv2
import numpy as np

#: Background texture size (h, w), px.
BG_SIZE = (1152, 1536)
_GLYPHS = "ABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789&%#"


def _palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) uint8 RGB colours around a random dominant hue."""
    hue0 = rng.uniform(0, 180)
    hues = (hue0 + rng.normal(0, 25, n) + (rng.random(n) < 0.35) * 90) % 180
    sat = rng.uniform(80, 255, n)
    val = rng.uniform(60, 255, n)
    hsv = np.stack([hues, sat, val], 1).astype(np.uint8)[None]
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0]


def make_texture(rng: np.random.Generator, h: int, w: int, palette: np.ndarray) -> np.ndarray:
    """A procedural texture: gradient, colour blocks, stripes, glyph noise, fine noise.

    Args:
        rng: Random generator (the texture is deterministic given its state).
        h: Height, px.
        w: Width, px.
        palette: (C, 3) uint8 RGB colours to draw from.

    Returns:
        (h, w, 3) uint8 RGB texture.
    """
    c0, c1 = palette[rng.integers(len(palette), size=2)].astype(np.float32)
    ang = rng.uniform(0, np.pi)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    s = (np.cos(ang) * xx / max(w, 1) + np.sin(ang) * yy / max(h, 1)).clip(0, 1)[..., None]
    img = (c0 * (1 - s) + c1 * s).astype(np.uint8)
    area = h * w
    for _ in range(int(rng.integers(2, 5 + area // 6000))):  # colour blocks
        x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
        bw, bh = int(rng.integers(3, max(4, w // 2))), int(rng.integers(3, max(4, h // 2)))
        col = tuple(int(v) for v in palette[rng.integers(len(palette))])
        cv2.rectangle(img, (x0, y0), (x0 + bw, y0 + bh), col, -1)
    if rng.random() < 0.7:  # stripes
        period = rng.uniform(4, 16)
        phase = rng.uniform(0, 2 * np.pi)
        stripe_ang = rng.uniform(0, np.pi)
        band = np.sin(
            (np.cos(stripe_ang) * xx + np.sin(stripe_ang) * yy) * 2 * np.pi / period + phase
        )
        y_lo, y_hi = sorted(rng.integers(0, h + 1, size=2))
        sel = np.zeros((h, w), bool)
        sel[y_lo:y_hi] = True
        sel &= band > 0.3
        img[sel] = palette[rng.integers(len(palette))]
    for _ in range(int(rng.integers(3, 6 + area // 2500))):  # glyph noise (text-like)
        text = "".join(rng.choice(list(_GLYPHS), size=int(rng.integers(2, 9))))
        org = (int(rng.integers(-10, w)), int(rng.integers(5, h + 10)))
        scale = float(rng.uniform(0.3, 1.4))
        col = (0, 0, 0) if rng.random() < 0.5 else (255, 255, 255)
        if rng.random() < 0.4:
            col = tuple(int(v) for v in palette[rng.integers(len(palette))])
        thick = int(rng.integers(1, 3))
        cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, col, thick, cv2.LINE_AA)
    noise = rng.integers(-14, 15, size=(h, w, 1), dtype=np.int16)
    return np.clip(img.astype(np.int16) + noise, 0, 255).astype(np.uint8)


def background_texture(seed: int) -> np.ndarray:
    """(h, w, 3) uint8 procedural background (table / clutter-like), deterministic."""
    rng = np.random.default_rng(seed)
    h, w = BG_SIZE
    small = make_texture(rng, h // 3, w // 3, _palette(rng, 6))
    img = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    detail = make_texture(rng, h // 2, w // 2, _palette(rng, 4))
    detail = cv2.resize(detail, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.addWeighted(img, 0.7, detail, 0.3, 0.0)
