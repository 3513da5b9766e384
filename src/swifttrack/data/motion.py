"""A FlyingChairs-like generator of crop pairs with analytic dense flow, for motion
pretraining (the role FlowNetS's FlyingChairs training plays in the thesis).

Each pair is drawn on the fly, batched, in torch (no disk): a textured background and up
to three textured star-shaped layers, the second of them a central shape that fills
about 1/2 to 2/3 of the crop like a tracked object in a SwiftTrack crop (the t-1 box
enlarged by 50 %). Frame 2 moves every layer by its own random similarity (translation
log-uniform from sub-pixel to ``max_shift_px``, a small rotation and scale change about
the layer's centre); both frames are composited by ``grid_sample`` from the same
textures, so the flow of frame 1 is the layers' motions blended by their alphas: exact
where one layer is visible.

Coordinates are ``grid_sample``'s normalised ``(x, y)`` in [-1, 1] (``align_corners=False``);
``px = (u + 1) * S / 2 - 0.5``, so one normalised unit is ``S / 2`` px.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

#: Bumped whenever what :func:`motion_pairs` draws changes (part of the pretrain cache key).
GENERATOR_VERSION = 2  # 2: the grids by multiply-adds (rounding differs from affine_grid)

#: Layers drawn back to front: background, central shape, distractor.
_N_LAYERS = 3
_CENTRAL = 1


@dataclass(frozen=True)
class MotionConfig:
    """What the generator draws (lengths in px of a 64-px crop; scaled with ``S / 64``).

    Args:
        max_shift_px: largest translation of a layer between the frames.
        min_shift_px: smallest (the magnitude is log-uniform in between).
        max_rot_deg: rotation uniform in +-this, degrees.
        max_scale: relative scale change uniform in +-this.
        central_fill: (low, high) side of the central shape as a fraction of the crop.
        p_distractor: probability of the distractor shape (drawn over the central one).
    """

    max_shift_px: float = 15.0
    min_shift_px: float = 0.2
    max_rot_deg: float = 10.0
    max_scale: float = 0.1
    central_fill: tuple[float, float] = (0.5, 0.7)
    p_distractor: float = 0.5

    def key(self) -> dict:
        """JSON-able settings with the generator version, for cache keys."""
        return {"version": GENERATOR_VERSION, **asdict(self)}


def texture_bank(n: int, side: int, g: torch.Generator) -> torch.Tensor:
    """(n, 3, side, side) textures in [0, 1]: multi-scale colour noise plus a grating.

    Noise at 4, 8, 16 and 32 cells a side (random amplitude each, bilinear), a sinusoid
    grating of random orientation, frequency (1-6 cycles a side), phase and colour, on a
    random base colour.
    """
    tex = torch.zeros(n, 3, side, side)
    for res in (4, 8, 16, 32):
        noise = torch.rand(n, 3, res, res, generator=g) - 0.5  # (n, 3, r, r)
        amp = torch.rand(n, 1, 1, 1, generator=g)
        tex += amp * F.interpolate(noise, size=(side, side), mode="bilinear", align_corners=False)
    lin = torch.linspace(-1, 1, side)
    ys, xs = torch.meshgrid(lin, lin, indexing="ij")
    phi = torch.rand(n, 1, 1, generator=g) * math.pi
    freq = 1 + 5 * torch.rand(n, 1, 1, generator=g)  # cycles per side
    phase = torch.rand(n, 1, 1, generator=g) * 2 * math.pi
    wave = torch.sin(math.pi * freq * (xs * phi.cos() + ys * phi.sin()) + phase)  # (n, s, s)
    colour = torch.rand(n, 3, 1, 1, generator=g) - 0.5
    tex = tex + 0.5 * torch.rand(n, 1, 1, 1, generator=g) * colour * wave[:, None]
    base = torch.rand(n, 3, 1, 1, generator=g)
    return (base + tex).clamp(0, 1)


def _similarity(centre: torch.Tensor, scale: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """(n, 2, 3) maps ``p = centre + scale * R(angle) q`` (normalised coordinates)."""
    c, s = angle.cos() * scale, angle.sin() * scale
    return torch.stack(
        [torch.stack([c, -s, centre[:, 0]], 1), torch.stack([s, c, centre[:, 1]], 1)], 1
    )


def _invert(A: torch.Tensor) -> torch.Tensor:
    """(n, 2, 3) inverse of affine maps ``p = M q + b``."""
    Minv = torch.linalg.inv(A[:, :, :2])
    return torch.cat([Minv, -Minv @ A[:, :, 2:]], 2)


def _compose(A: torch.Tensor, B: torch.Tensor) -> torch.Tensor:
    """(n, 2, 3) ``A o B`` (B first)."""
    return torch.cat([A[:, :, :2] @ B[:, :, :2], A[:, :, :2] @ B[:, :, 2:] + A[:, :, 2:]], 2)


def _grid(A: torch.Tensor, S: int) -> torch.Tensor:
    """(n, S, S, 2) points ``A p`` of every pixel centre p of an S x S crop, (n, 2, 3) maps.

    ``F.affine_grid``'s points (``align_corners=False``), as three broadcast multiply-adds:
    its batched (S S, 3) x (3, 2) matmul was a third of the generator's time.
    """
    c = torch.linspace(-1, 1, S, dtype=A.dtype) * ((S - 1) / S)  # pixel centres, normalised
    x, y = c.view(1, 1, S), c.view(1, S, 1)
    a = A[:, :, :, None, None]  # (n, 2, 3, 1, 1)
    return (a[:, :, 0] * x + a[:, :, 1] * y + a[:, :, 2]).permute(0, 2, 3, 1)


def _alpha(q: torch.Tensor, shape: torch.Tensor, sharp: float) -> torch.Tensor:
    """(n, S, S) soft mask of a star shape at canonical points q (n, S, S, 2).

    The boundary radius is ``r(t) = 1 + a2 cos 2t + b2 sin 2t + a3 cos 3t + b3 sin 3t``
    (``shape`` (n, 4) = a2, b2, a3, b3): ellipse-like to triangle-like blobs, the harmonics
    by the angle-addition recurrence (no atan2).
    """
    x, y = q[..., 0], q[..., 1]
    r = (x * x + y * y).clamp_min(1e-12).sqrt()
    c1, s1 = x / r, y / r
    c2, s2 = c1 * c1 - s1 * s1, 2 * c1 * s1
    c3, s3 = c2 * c1 - s2 * s1, s2 * c1 + c2 * s1
    k = shape[:, :, None, None]  # (n, 4, 1, 1)
    bound = 1 + k[:, 0] * c2 + k[:, 1] * s2 + k[:, 2] * c3 + k[:, 3] * s3
    return torch.sigmoid((bound - r) * sharp)


def _motions(n: int, S: int, mc: MotionConfig, g: torch.Generator) -> tuple[torch.Tensor, ...]:
    """Per-layer motion: translation (n, 2) normalised, rotation (n,) rad, scale (n,)."""
    lo, hi = math.log(mc.min_shift_px), math.log(mc.max_shift_px)
    mag_px = torch.exp(lo + (hi - lo) * torch.rand(n, generator=g)) * S / 64
    direction = torch.rand(n, generator=g) * 2 * math.pi
    shift = torch.stack([direction.cos(), direction.sin()], 1) * (mag_px * 2 / S)[:, None]
    rot = (torch.rand(n, generator=g) * 2 - 1) * math.radians(mc.max_rot_deg)
    scale = 1 + (torch.rand(n, generator=g) * 2 - 1) * mc.max_scale
    return shift, rot, scale


def _placements(B: int, mc: MotionConfig, g: torch.Generator) -> tuple[torch.Tensor, ...]:
    """Frame-1 similarity of each layer (B, L, 2, 3) and each layer's presence (B, L)."""
    L = _N_LAYERS
    centre = (torch.rand(B, L, 2, generator=g) * 2 - 1) * 0.8
    size = 0.15 + 0.35 * torch.rand(B, L, generator=g)  # half-side, normalised
    lo, hi = mc.central_fill
    centre[:, _CENTRAL] = (torch.rand(B, 2, generator=g) * 2 - 1) * 0.1
    size[:, _CENTRAL] = lo + (hi - lo) * torch.rand(B, generator=g)
    centre[:, 0], size[:, 0] = 0.0, 1.0  # background: the identity, texture over the crop
    angle = torch.rand(B, L, generator=g) * 2 * math.pi
    angle[:, 0] = 0.0
    A1 = _similarity(centre.reshape(-1, 2), size.reshape(-1), angle.reshape(-1))
    present = torch.rand(B, L, generator=g) < mc.p_distractor
    present[:, 0] = present[:, _CENTRAL] = True
    return A1.reshape(B, L, 2, 3), present


class MotionPairs:
    """Draws batches of crop pairs with their analytic motion.

    Textures come from a bank drawn once (:func:`texture_bank`, ``bank`` textures of
    ``S`` px); every layer of every pair samples one of them through its own random
    placement, so pairs stay diverse while a batch costs only the warps.

    Args:
        S: crop side, px.
        seed: seeds the bank and every batch: the same seed gives the same batches.
        mc: what to draw.
        bank: textures in the bank.
    """

    def __init__(self, S: int, seed: int, mc: MotionConfig = MotionConfig(), bank: int = 512):
        self.S, self.mc = S, mc
        self.g = torch.Generator().manual_seed(seed)
        self.bank = texture_bank(bank, S, self.g)  # (bank, 3, S, S)

    def __call__(
        self, B: int, grid: int = 8, dense: bool = False, flow: bool = False
    ) -> dict[str, torch.Tensor]:
        """A batch of B pairs.

        Args:
            B: pairs.
            grid: side G of the coarse flow grid (cell centres of a G x G grid).
            dense: also return the per-pixel ``flow`` and ``visible`` (tests, figures).
            flow: also return the per-pixel ``flow`` (pretraining's dense targets); the
                same numbers as ``dense``'s, without the cost of ``visible``.

        Returns:
            dict with
            ``x`` (B, 6, S, S) float in [0, 1]: frame 1 in channels 0-2, frame 2 in 3-5
            (the SwiftTrack input layout, previous crop first);
            ``flow_grid`` (B, 2, G, G): displacement of frame 1's points at the grid's cell
            centres to frame 2, px (x, y);
            ``central`` (B, 4): the central shape's motion: translation of its centre
            (x, y) in px, rotation in rad, log of the scale change;
            with ``dense``: ``flow`` (B, 2, S, S), the displacement of every frame-1 pixel,
            px; ``visible`` (B, S, S) bool, frame-1 pixels of one layer, unoccluded (alpha
            > 0.99, nothing above it over 0.01) in both frames and inside the crop in
            frame 2, where the flow is exact.
        """
        S, mc, g, L = self.S, self.mc, self.g, _N_LAYERS
        A1, present = _placements(B, mc, g)  # (B, L, 2, 3), (B, L)
        A1 = A1.reshape(-1, 2, 3)  # (B L, 2, 3)
        shift, rot, scale = _motions(B * L, S, mc, g)
        centre = A1[:, :, 2]
        # D: p -> centre + shift + scale R(rot) (p - centre), the layer's motion 1 -> 2.
        ones, zeros = torch.ones_like(scale), torch.zeros_like(rot)
        D = _compose(
            _similarity(centre + shift, scale, rot), _invert(_similarity(centre, ones, zeros))
        )
        tex = self.bank[torch.randint(len(self.bank), (B * L,), generator=g)]
        shape = (torch.rand(B * L, 4, generator=g) * 2 - 1) * torch.tensor([0.3, 0.3, 0.15, 0.15])
        layers = _Layers(S, present, shape)
        A2 = _compose(D, A1)
        # (B, 3, S, S) frames, their (B, L, S, S) alphas
        frames = [layers.render(tex, A, S) for A in (A1, A2)]
        central = torch.cat(
            [
                shift.reshape(B, L, 2)[:, _CENTRAL] * (S / 2),
                rot.reshape(B, L)[:, _CENTRAL, None],
                scale.reshape(B, L)[:, _CENTRAL, None].log(),
            ],
            1,
        )
        out = {
            "x": torch.cat([frames[0][0], frames[1][0]], 1),
            "flow_grid": layers.flow(A1, D, grid) * (S / 2),
            "central": central,
        }
        if dense or flow:
            # Frame 1's alphas at the pixel centres are the render's: not computed again.
            out["flow"] = layers.flow(A1, D, S, alpha=frames[0][1]) * (S / 2)  # (B, 2, S, S) px
        if dense:
            eye = torch.eye(2, 3).expand(B, 2, 3)
            target = _grid(eye, S) + out["flow"].permute(0, 2, 3, 1) * (2 / S)  # (B, S, S, 2)
            out["visible"] = _visible([frames[0][1], frames[1][1]], target, S)
        return out


class _Layers:
    """The layers of a batch: presence (B, L) and star shapes (B L, 4); layer 0 is the
    background (alpha 1 everywhere). Edges are as soft at any grid side as in the S-px
    frames, so a coarse flow is the dense one at the same points."""

    def __init__(self, S: int, present: torch.Tensor, shape: torch.Tensor) -> None:
        self.S, self.present, self.shape = S, present, shape
        self.B, self.L = present.shape

    def alpha(self, A: torch.Tensor, side: int) -> torch.Tensor:
        """(B, L, side, side) alphas at the cell centres of a side x side grid, frame maps
        A (B L, 2, 3); also returns the canonical points (B L, side, side, 2)."""
        B, L = self.B, self.L
        q = _grid(_invert(A), side)  # (B L, side, side, 2): canonical coordinates
        qs = q.reshape(B, L, side, side, 2)[:, 1:].reshape(-1, side, side, 2)
        a = _alpha(qs, self.shape.reshape(B, L, 4)[:, 1:].reshape(-1, 4), sharp=self.S / 2)
        a = a.reshape(B, L - 1, side, side) * self.present[:, 1:, None, None]
        return torch.cat([torch.ones(B, 1, side, side), a], 1), q

    def render(self, tex: torch.Tensor, A: torch.Tensor, S: int) -> tuple[torch.Tensor, ...]:
        """Frame (B, 3, S, S) of textures (B L, 3, S, S) placed by A, and its alphas."""
        a, q = self.alpha(A, S)
        img = F.grid_sample(tex, q, padding_mode="reflection", align_corners=False)
        return _over(img.reshape(self.B, self.L, 3, S, S), a), a

    def flow(
        self, A1: torch.Tensor, D: torch.Tensor, side: int, alpha: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(B, 2, side, side) frame-1 displacement at the cell centres, normalised units:
        each layer's ``D p - p`` blended by frame 1's alphas (``alpha``, (B, L, side, side),
        when the caller has them already)."""
        a = self.alpha(A1, side)[0] if alpha is None else alpha
        disp = _grid(D - torch.eye(2, 3), side)  # (B L, side, side, 2)
        disp = disp.reshape(self.B, self.L, side, side, 2).permute(0, 1, 4, 2, 3)
        return _over(disp, a)


def _over(layers: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """(B, C, S, S) back-to-front "over" compositing of (B, L, C, S, S) by (B, L, S, S)."""
    out = layers[:, 0]
    for i in range(1, layers.shape[1]):
        a = alpha[:, i, None]
        out = out * (1 - a) + layers[:, i] * a
    return out


def _top(alpha: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Index (B, S, S) of the topmost layer with alpha > 0.5, and its alpha."""
    L = alpha.shape[1]
    order = torch.arange(L).reshape(1, L, 1, 1)
    idx = torch.where(alpha > 0.5, order, torch.zeros_like(order)).amax(1)
    return idx, alpha.gather(1, idx[:, None]).squeeze(1)


def _visible(alphas: list[torch.Tensor], target: torch.Tensor, S: int) -> torch.Tensor:
    """(B, S, S) frame-1 pixels whose topmost layer is also topmost at their frame-2
    position, both with alpha > 0.99, and nothing above it partly covering either."""
    idx1, a1 = _top(alphas[0])
    t = target.clamp(-1, 1)
    a2 = F.grid_sample(alphas[1], t, mode="nearest", align_corners=False)  # (B, L, S, S)
    idx2, top2 = _top(a2)
    above1 = _above(alphas[0], idx1)
    above2 = _above(a2, idx1)
    inside = (target.abs() < 1 - 2 / S).all(-1)
    return (idx1 == idx2) & (a1 > 0.99) & (top2 > 0.99) & (above1 < 0.01) & (above2 < 0.01) & inside


def _above(alpha: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """(B, S, S) largest alpha of the layers above layer ``idx`` at each pixel."""
    L = alpha.shape[1]
    order = torch.arange(L).reshape(1, L, 1, 1)
    return torch.where(order > idx[:, None], alpha, torch.zeros_like(alpha)).amax(1)


def dihedral(batch: dict[str, torch.Tensor], code: torch.Tensor | int) -> dict[str, torch.Tensor]:
    """Each pair moved by one of the 8 symmetries of the square, flow and motion with it.

    ``code`` (B,) int in 0..7 (or one int for the whole batch: no per-pair selection, the
    cheap path), bit 4: transpose (x <-> y) first, then bit 1: mirror x, bit 2: mirror y.
    A pixel-grid symmetry maps pixel centres onto pixel centres, so the moved pair's flow
    is the moved flow exactly: a mirror negates the flow's component across it and the
    rotation; a transpose swaps the flow's components and the translation's, and negates
    the rotation. The log-scale change is kept.

    Args:
        batch: ``x`` (B, 6, S, S), ``flow_grid`` (B, 2, G, G), ``central`` (B, 4) and, if
            present, ``flow`` (B, 2, S, S), as :class:`MotionPairs` draws them.
        code: (B,) the symmetry of each pair.
    """
    out = dict(batch)
    spatial = [k for k in ("x", "flow_grid", "flow") if k in out]
    flows = [k for k in ("flow_grid", "flow") if k in out]
    c = out["central"].clone()

    def where(bit: int, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        if isinstance(code, int):
            return a if code & bit else b
        m = (code & bit).bool().view(-1, *([1] * (a.dim() - 1)))
        return torch.where(m, a, b)

    for k in spatial:
        out[k] = where(4, out[k].transpose(-1, -2), out[k])
    for k in flows:
        out[k] = where(4, out[k].flip(1), out[k])  # (u, v) -> (v, u)
    c = where(4, torch.stack([c[:, 1], c[:, 0], -c[:, 2], c[:, 3]], 1), c)
    for bit, axis, comp in ((1, -1, 0), (2, -2, 1)):
        for k in spatial:
            out[k] = where(bit, out[k].flip(axis), out[k])
        sign = torch.ones(2, 1, 1)
        sign[comp] = -1
        for k in flows:
            out[k] = where(bit, out[k] * sign, out[k])
        flip = torch.ones(4)
        flip[comp], flip[2] = -1, -1
        c = where(bit, c * flip, c)
    out["central"] = c
    return out


class MotionReplay:
    """Batches drawn from a replay pool of :class:`MotionPairs` pairs, each batch moved by a
    random symmetry of the square (:func:`dihedral`); ``fresh`` new pairs replace the oldest ones
    before every batch. Drawing a pair costs about as much as a compact trunk's step on it,
    so a batch of B pairs with ``fresh`` = B / 4 costs a quarter of the generator's time,
    and the symmetries keep the pairs seen distinct.

    The frames are kept as uint8 (what a camera gives), the flows as fp16 (0.01 px).

    Args:
        gen: the generator (its seed seeds the pool's draws).
        pool: pairs kept.
        fresh: new pairs a batch.
        grid: side G of the flow grid.
    """

    def __init__(self, gen: MotionPairs, pool: int, fresh: int, grid: int) -> None:
        self.gen, self.fresh, self.grid, self.g = gen, fresh, grid, gen.g
        parts = [self._draw(min(64, pool - i)) for i in range(0, pool, 64)]
        self.pool = {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        self.size, self._next = pool, 0

    def _draw(self, n: int) -> dict[str, torch.Tensor]:
        b = self.gen(n, grid=self.grid, flow=True)
        return {
            "x": (b["x"] * 255).round().to(torch.uint8),
            "flow_grid": b["flow_grid"].half(),
            "flow": b["flow"].half(),
            "central": b["central"],
        }

    def __call__(self, B: int) -> dict[str, torch.Tensor]:
        """A batch of B pairs, as :class:`MotionPairs` with ``flow=True`` returns it."""
        new = self._draw(self.fresh)
        slots = (self._next + torch.arange(self.fresh)) % self.size
        self._next = int(slots[-1] + 1) % self.size
        for k, v in new.items():
            self.pool[k][slots] = v
        idx = torch.randint(self.size, (B,), generator=self.g)
        batch = {
            "x": self.pool["x"][idx].float() / 255,
            "flow_grid": self.pool["flow_grid"][idx].float(),
            "flow": self.pool["flow"][idx].float(),
            "central": self.pool["central"][idx],
        }
        # One symmetry a batch (per pair, the selection cost more than a compact step's
        # share of the generator); over the steps every pair meets all eight.
        return dihedral(batch, int(torch.randint(8, (1,), generator=self.g)))
