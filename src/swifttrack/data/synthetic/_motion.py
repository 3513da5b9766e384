"""Hand-held camera motion like YCB-Video's: still stretches, shake and fast sweeps.

YCB-Video's objects stand still on a table while a person moves the camera. Its motion
is heavy-tailed (thesis Tables 4.1, 4.2): after 10 frames half of the objects are still
fully inside their box enlarged by 10 %, and 7.5 % have moved by more than the box. The
smooth sinusoids of the ``smooth`` preset cannot give both, and neither can any smooth
motion: a camera fast enough to move an object by its box in 10 frames moves it by a
tenth of its box in one, where YCB-Video keeps 97 % of its objects inside a box enlarged
by 10 % after one frame. :func:`handheld_camera` is a segment process instead: the
camera holds a view (hand tremor only) or drifts to a new one at a speed drawn from a
log-normal, its angles and depth pulled back towards the table so that objects leave the
view and come back; now and then the hand jerks, moving the view by a log-normal angle
within a frame or two (the few pairs that see a jerk at a 1-frame gap are ten times as
many at 10). The parameters of :class:`HandheldMotion` are fitted to the thesis's crop
statistics (:mod:`~swifttrack.data.synthetic._fit`); the fit's result is the class's
defaults.

Angles in radians, lengths in millimetres, time in frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

#: Frames simulated before a scene starts: a short train scene begins anywhere in the
#: process (mid-sweep, still or shaking), not at its rest state.
BURN_IN_FRAMES = 150


@dataclass(frozen=True)
class HandheldMotion:
    """Parameters of the hand-held camera process (see the module docstring).

    The defaults are the fit's best of 540 trials in three rounds, 2026-12-21 (``python -m
    swifttrack.data.synthetic.fit_motion`` in two workers on one stored study, 12 then 40
    simulated 1000-frame videos a trial, each round started from the last one's best; the
    first round from hand-set frequent short jerks: about one every 70 frames, each moving
    the view by about a box within two frames, with slow sweeps between). On 48 videos the
    fit did not see (``--show --videos 48``) the largest cell error is 5.3 points (8.9 for
    the first fit's defaults, 33 for ``smooth``), with 95 % of object-frames in view. The
    cells more than 3 points off: 10 frames, +30 %, partial 24.0 % against 29.3 % and found
    70.0 against 66.4; 20 frames, +10 %, found 36.4 against 32.0; 10 frames, +50 %, missed
    5.1 against 0.9 and found 80.8 against 83.9. YCB-Video's "missed" falls from 7.5 % to
    0.9 % between a crop enlarged by 10 % and one by 50 %: most objects that leave the first
    still touch the second, a displacement within 1.05-1.25 boxes. A camera's motion moves
    every object by about as many pixels, and the objects' boxes differ fourfold (69 to 273
    px, 5th to 95th percentile), so a jerk that just clears a small object's box is well
    inside a large one's.

    Attributes:
        segment_frames: Mean length of a segment (hold or sweep), frames (geometric).
        p_still: Probability that a segment holds the view (tremor only).
        sweep_rad: Half-range of a sweep's target yaw and pitch around the table, rad.
        roll_ratio: Target roll range as a fraction of ``sweep_rad``.
        speed_rad: Median sweep speed, rad per frame (x the focal length: px per frame).
        speed_sigma: Log-normal sigma of the sweep speed.
        depth_mm: Half-range of a segment's target depth offset, mm.
        mm_per_rad: Depth speed of a sweep per rad of angular speed, mm.
        shake_rad: Hand tremor, rad (sd of an AR(1) process on each angle).
        shake_rho: Frame-to-frame correlation of the tremor.
        ease: Smoothing of the velocity (0 = instant starts and stops, < 1).
        jerk_rate: Jerks per frame.
        jerk_rad: Median angle of a jerk, rad.
        jerk_sigma: Log-normal sigma of a jerk's angle.
        jerk_frames: Frames a jerk takes.
        object_scale: Speed of the objects' own drift and tumble (the ``smooth`` preset's
            = 1; YCB-Video's objects stand still).
        blur: Exposure as a fraction of a frame: motion blur of ``blur`` x the image
            speed, px.
    """

    segment_frames: float = 62.17
    p_still: float = 0.36
    sweep_rad: float = 0.08324
    roll_ratio: float = 0.3
    speed_rad: float = 0.002166
    speed_sigma: float = 0.5907
    depth_mm: float = 11.04
    mm_per_rad: float = 1000.0
    shake_rad: float = 0.0002557
    shake_rho: float = 0.8056
    ease: float = 0.5627
    jerk_rate: float = 0.01401
    jerk_rad: float = 0.1712
    jerk_sigma: float = 0.1326
    jerk_frames: int = 2
    object_scale: float = 0.25
    blur: float = 0.5


def _segments(rng: np.random.Generator, n: int, m: HandheldMotion) -> list[tuple[int, bool]]:
    """``(length, still)`` segments covering ``n`` frames."""
    out, total = [], 0
    p = 1.0 / max(1.0, m.segment_frames)
    while total < n:
        length = int(rng.geometric(p))
        out.append((length, bool(rng.random() < m.p_still)))
        total += length
    return out


def handheld_camera(
    rng: np.random.Generator, F: int, m: HandheldMotion
) -> tuple[np.ndarray, np.ndarray]:
    """A hand-held camera's trajectory about the world origin (world = the rest view).

    Args:
        rng: the scene's generator (draws in a fixed order).
        F: frames.
        m: the process's parameters.

    Returns:
        ``(R_w2c, t_w2c)``: (F, 3, 3) rotations and (F, 3) translations, mm, world to
        camera.
    """
    n = F + BURN_IN_FRAMES
    angle = np.zeros((n, 3))  # yaw, pitch, roll offsets (rotation vector), rad
    depth = np.zeros(n)  # mm, along the rest view's axis
    a, z = np.zeros(3), 0.0
    va, vz = np.zeros(3), 0.0
    target_a, target_z, speed = np.zeros(3), 0.0, 0.0
    t = 0
    span = np.array([1.0, 1.0, m.roll_ratio]) * m.sweep_rad
    jerk, jerk_left = np.zeros(3), 0
    for length, still in _segments(rng, n, m):
        draw_a = rng.uniform(-1.0, 1.0, 3) * span
        draw_z = float(rng.uniform(-1.0, 1.0)) * m.depth_mm
        draw_speed = m.speed_rad * math.exp(m.speed_sigma * float(rng.standard_normal()))
        if not still:
            target_a, target_z, speed = draw_a, draw_z, draw_speed
        jerks = rng.random(length) < m.jerk_rate
        jerk_draws = rng.standard_normal((length, 4))
        for i in range(length):
            if t == n:
                break
            if jerks[i] and jerk_left == 0:  # the hand re-aims: a step of a log-normal angle
                d = np.array([jerk_draws[i, 0], jerk_draws[i, 1], 0.0])
                d /= max(float(np.linalg.norm(d)), 1e-12)
                if float(d @ a) > 0 and float(np.linalg.norm(a[:2])) > m.sweep_rad:
                    d = -d  # back towards the table
                size = m.jerk_rad * math.exp(m.jerk_sigma * float(jerk_draws[i, 2]))
                jerk_left = max(1, int(m.jerk_frames))
                jerk = d * size / jerk_left
            if jerk_left:
                a = a + jerk
                jerk_left -= 1
            if still:
                want_a, want_z = np.zeros(3), 0.0
            else:
                d = target_a - a
                dist = float(np.linalg.norm(d))
                want_a = d * min(1.0, speed / dist) if dist > 1e-12 else np.zeros(3)
                dz = target_z - z
                step_z = speed * m.mm_per_rad
                want_z = float(np.clip(dz, -step_z, step_z))
            va = m.ease * va + (1.0 - m.ease) * want_a
            vz = m.ease * vz + (1.0 - m.ease) * want_z
            a, z = a + va, z + vz
            angle[t], depth[t] = a, z
            t += 1
    shake = np.zeros((n, 3))
    innov = m.shake_rad * math.sqrt(max(0.0, 1.0 - m.shake_rho**2))
    noise = rng.standard_normal((n, 3)) * innov
    for i in range(1, n):
        shake[i] = m.shake_rho * shake[i - 1] + noise[i]
    angle = (angle + shake)[BURN_IN_FRAMES:]
    depth = depth[BURN_IN_FRAMES:]
    R_w2c = Rotation.from_rotvec(angle).as_matrix()
    t_w2c = np.zeros((F, 3))
    t_w2c[:, 2] = depth
    return R_w2c, t_w2c


def image_velocity(R_w2c: np.ndarray, t_w2c: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(F, 2) image motion per frame, px, of the rest view's centre point 1 m away (0 at
    frame 0): the camera's share of every object's motion, for motion blur."""
    p = np.einsum("fij,j->fi", R_w2c, np.array([0.0, 0.0, 1000.0])) + t_w2c
    uv = (p @ K.T)[:, :2] / p[:, 2:3]
    v = np.zeros_like(uv)
    v[1:] = np.diff(uv, axis=0)
    return v


def blur_kernel(velocity_px: np.ndarray) -> np.ndarray | None:
    """A normalised line kernel along an image velocity (px per exposure), None when the
    blur is under a pixel.

    Args:
        velocity_px: (2,) the image motion during the exposure, px (x right, y down).
    """
    length = float(np.hypot(*velocity_px))
    if length < 1.0:
        return None
    k = 2 * int(math.ceil(length / 2)) + 1
    kernel = np.zeros((k, k), np.float32)
    c = k // 2
    steps = max(2, int(math.ceil(length * 4)))
    for s in np.linspace(-0.5, 0.5, steps):
        x, y = c + s * velocity_px[0], c + s * velocity_px[1]
        x0, y0 = int(math.floor(x)), int(math.floor(y))
        fx, fy = x - x0, y - y0
        for dx, dy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                          (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):  # fmt: skip
            if 0 <= x0 + dx < k and 0 <= y0 + dy < k:
                kernel[y0 + dy, x0 + dx] += w
    return kernel / kernel.sum()
