"""Mirrored pairs: the training augmentation (``augmentation.flip``) and the
mirror-averaged prediction (``model.mirror``), both applied around the network.

A pair mirrored left-right (or top-bottom) is a pair of a mirrored scene whose motion is
the mirrored motion. Rather than mirroring every target, the training step mirrors both
crops of a pair, runs the network, and mirrors its outputs back
(:func:`unflip_outputs`), so the loss compares them with the pair's own targets, for any
loss. Mirroring about the crop's vertical centre line negates the crop-relative x of the
box centre (``centre[:, 0]``) and of the translation (``trans[:, 0]``, ``vx`` in crop
widths); the box size and ``vz`` are unchanged. The rotation is conjugated by the camera
mirror ``F = diag(-1, 1, 1)`` (exact for an object on the optical axis, and a close
approximation at a crop's field of view). Top-bottom works alike on y.

:func:`mirror_averaged` predicts a pair as the mean of the network's outputs on the pair
and, mirrored back, on its left-right mirror image: two passes whose errors partly cancel.

Time reversal (``model.reverse``) is the other view: the pair with its crops swapped
(t, t-1) shows the inverse motion in the same crop window, and every one of the 16 raw
outputs of the inverse motion is the negative of the forward one (the box centre shift and
log size ratio, ``vx``, ``vy``, ``vz = log(z_prev / z_cur)``, and the rotation head, whose
Cayley map of ``-raw`` is ``R_delta^T``). Averaging a pair with its reversal cancels any
bias that does not depend on the frames' order, such as a drift the network reads into a
still object cut by the image's edge. The symmetry is exact for the motion between the two
frames, not for the part of a prediction that corrects the t-1 estimate's own error (the
targets run from the estimate, whose box places the crop window): in the reversed pass the
t-1 object sits in the current crop, so that correction is not reversed. Measured on
4000-step checkpoints (docs/RESULTS.md, 2026-12-25): on two, the negated reversed pass's
x/y is 0.71-0.77 of the forward one's on the validation pairs inside the crop; on ten, the
average lowers the ADD all the same, by 0.2 mm on S-10F and D-10F on average (on 8 and 9 of the
10), though its depth part rises by about 0.05 mm. :func:`averaged` runs every
combination of the views a model has (:func:`views`): 1, 2 or 4 passes.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from swifttrack.geometry import rotation_from_raw

PredictFn = Callable[[torch.Tensor], dict[str, torch.Tensor]]


def random_flips(batch_size: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Random mirror signs of a batch: each pair is mirrored in x and in y with probability 1/2.

    Returns:
        (B, 2) float, ``-1`` where the pair is mirrored along that image axis, else ``1``.
    """
    bits = torch.randint(0, 2, (batch_size, 2), generator=generator)
    return 1.0 - 2.0 * bits.float()


def flip_images(image: torch.Tensor, signs: torch.Tensor) -> torch.Tensor:
    """Mirror each pair's crops where its sign is -1.

    Args:
        image: (B, C, S, S) the pair's crops (all channels are mirrored alike).
        signs: (B, 2) from :func:`random_flips`: x (width) then y (height).

    Returns:
        (B, C, S, S), a new tensor.
    """
    fx = (signs[:, 0] < 0).view(-1, 1, 1, 1)
    fy = (signs[:, 1] < 0).view(-1, 1, 1, 1)
    image = torch.where(fx, image.flip(-1), image)
    return torch.where(fy, image.flip(-2), image)


def unflip_outputs(out: dict[str, torch.Tensor], signs: torch.Tensor) -> dict[str, torch.Tensor]:
    """The network's outputs on mirrored pairs, mirrored back to the pairs' own frame.

    Args:
        out: network outputs: ``centre`` (B, 2) and ``trans`` (B, 3) in crop units,
            ``size`` (B, 2), ``R_delta`` (B, 3, 3) and, when present, ``rot_raw`` (B, 9).
        signs: (B, 2) the mirror signs the inputs were flipped with.

    Returns:
        a new dict; keys other than these pass through unchanged.
    """
    s = signs.to(out["centre"].dtype)
    res = dict(out)
    res["centre"] = out["centre"] * s
    res["trans"] = torch.cat([out["trans"][:, :2] * s, out["trans"][:, 2:]], dim=1)
    f = torch.cat([s, torch.ones_like(s[:, :1])], dim=1)  # (B, 3) diagonal of F
    F2 = f[:, :, None] * f[:, None, :]  # (B, 3, 3): F A F for diagonal F
    res["R_delta"] = out["R_delta"] * F2.to(out["R_delta"].dtype)
    if "rot_raw" in out:
        B = out["rot_raw"].shape[0]
        res["rot_raw"] = (out["rot_raw"].view(B, 3, 3) * F2.to(out["rot_raw"].dtype)).view(B, 9)
    return res


def mirror_averaged(predict: PredictFn, stacked: bool = False) -> PredictFn:
    """``predict`` averaged over each pair and its left-right mirror image.

    Args:
        predict: ``image (B, 6, S, S) -> outputs`` (``centre``, ``size``, ``trans``,
            ``rot_raw``, ``R_delta``), any backend.
        stacked: run both passes as one call of batch 2B (for a network that takes any
            batch, eager: a batch-1 pair costs about 0.7 of two calls); False: two calls at
            the caller's batch, so that a compiled backend sees the batch it was built for.

    Returns:
        a predict function of the same contract: ``centre``, ``size``, ``trans`` and
        ``rot_raw`` are the means of the two passes (the mirrored one mirrored back) and
        ``R_delta`` the rotation of the mean ``rot_raw``.
    """
    return averaged(predict, ("mirror",), stacked)


def raw_mirror_signs() -> torch.Tensor:
    """The signs that mirror the 16 raw head outputs (``centre``, ``size``, ``trans``,
    ``rot_raw`` in :data:`~swifttrack.models.HEADS` order) of a left-right mirrored pair
    back, as :func:`unflip_outputs` does: ``raw_back = raw_mirrored * signs``.

    Returns:
        (16,) float32 of +-1 (what a compiled graph of :func:`mirror_averaged` multiplies by).
    """
    from swifttrack.models import HEADS

    ones = {k: torch.ones(1, n) for k, n in HEADS.items()}
    ones["R_delta"] = torch.ones(1, 3, 3)
    back = unflip_outputs(ones, torch.tensor([[-1.0, 1.0]]))
    return torch.cat([back[k] for k in HEADS], dim=1)[0]


#: The views a prediction can average over: the left-right mirror image and the time reversal.
VIEWS = ("mirror", "reverse")
#: The outputs a view brings back and averages (``R_delta`` follows from ``rot_raw``).
KEYS = ("centre", "size", "trans", "rot_raw")


def views(model: torch.nn.Module) -> tuple[str, ...]:
    """The views ``model`` is evaluated with: ``"mirror"`` where ``model.mirror`` is set,
    ``"reverse"`` where ``model.reverse`` is (a model saved before it existed: off)."""
    return tuple(v for v in VIEWS if getattr(model, v, False))


def as_views(spec: bool | tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """A backend's ``mirror`` argument as views: ``True`` is the left-right mirror alone (what
    it meant before time reversal), ``False`` none, a sequence its views in :data:`VIEWS` order.

    Raises:
        ValueError: a view that is not in :data:`VIEWS`.
    """
    if isinstance(spec, bool):
        return ("mirror",) if spec else ()
    bad = [v for v in spec if v not in VIEWS]
    if bad:
        raise ValueError(f"unknown prediction view(s) {bad}: expected some of {list(VIEWS)}")
    return tuple(v for v in VIEWS if v in spec)


def view_passes(spec: tuple[str, ...]) -> list[tuple[bool, bool]]:
    """``(mirrored, reversed)`` of each pass the views need, the plain pass first: 1, 2 or 4."""
    flips = (False, True) if "mirror" in spec else (False,)
    swaps = (False, True) if "reverse" in spec else (False,)
    return [(f, r) for r in swaps for f in flips]


def view_inputs(image: torch.Tensor, spec: tuple[str, ...]) -> torch.Tensor:
    """Every pass's input as one batch, pass-major.

    Args:
        image: (B, C, S, S) crop pairs, the previous crop's channels first (C even).
        spec: views (:func:`as_views`).

    Returns:
        (P * B, C, S, S), P = ``len(view_passes(spec))``; the first B rows are ``image``.
    """
    half = image.shape[1] // 2
    parts = []
    for flip, rev in view_passes(spec):
        x = torch.cat([image[:, half:], image[:, :half]], dim=1) if rev else image
        parts.append(x.flip(-1) if flip else x)
    return torch.cat(parts) if len(parts) > 1 else image


def raw_view_signs(spec: tuple[str, ...]) -> torch.Tensor:
    """What brings each pass's 16 raw outputs back to the pair's own motion.

    Returns:
        (P, 16) float32 of +-1, rows in :func:`view_passes` order: the mirror's
        :func:`raw_mirror_signs`, the reversal's ``-1`` everywhere, both their product.
    """
    lr = raw_mirror_signs()
    rows = [(lr if flip else torch.ones_like(lr)) * (-1.0 if rev else 1.0)
            for flip, rev in view_passes(spec)]  # fmt: skip
    return torch.stack(rows)


def averaged(predict: PredictFn, spec: tuple[str, ...], stacked: bool = True) -> PredictFn:
    """``predict`` averaged over the views ``spec``: with ``stacked`` every pass in one call
    of batch P * B (``predict`` must take any batch: eager or a compiled ``dynamic``
    backend), else one call a pass at the caller's batch; no views: ``predict`` itself.

    Returns:
        a predict function of the same contract: ``centre``, ``size``, ``trans`` and
        ``rot_raw`` are the means of the passes (each brought back by
        :func:`raw_view_signs`) and ``R_delta`` the rotation of the mean ``rot_raw``.
    """
    spec = as_views(spec)
    if not spec:
        return predict
    from swifttrack.models import HEAD_SLICES

    signs = raw_view_signs(spec)  # (P, 16)
    P = signs.shape[0]

    def run(image: torch.Tensor) -> dict[str, torch.Tensor]:
        B = image.shape[0]
        x = view_inputs(image, spec)
        if stacked:
            out = predict(x)
        else:
            calls = [predict(part) for part in x.split(B)]
            out = {k: torch.cat([c[k] for c in calls]) for k in (*KEYS, "R_delta")}
        res = {}
        for k in KEYS:
            s = signs[:, HEAD_SLICES[k]].to(out[k].device, out[k].dtype)  # (P, n)
            res[k] = (out[k].reshape(P, B, -1) * s[:, None, :]).mean(0)
        res["R_delta"] = rotation_from_raw(res["rot_raw"].float()).to(out["R_delta"].dtype)
        return res

    return run


def predictor(model: torch.nn.Module) -> PredictFn:
    """How ``model`` predicts: :func:`averaged` over its views (``model.mirror``,
    ``model.reverse``; every pass in one call), else the network itself."""
    return averaged(model, views(model))
