"""Mirrored pairs: flip augmentation, mirror-averaged prediction (swifttrack.models.mirror)."""

import torch

from swifttrack.geometry import rotation_from_raw
from swifttrack.models.mirror import flip_images, mirror_averaged, random_flips, unflip_outputs


def _centroid_tracker(image: torch.Tensor) -> dict[str, torch.Tensor]:
    """A motion reader with no learned parts: the intensity centroid of the t crop minus
    the t-1 crop's, in crop units, as the box centre and the translation's x/y."""
    B, _, S, _ = image.shape
    lin = (torch.arange(S, dtype=image.dtype) + 0.5) / S - 0.5  # crop units about the centre

    def centroid(x):  # (B, 3, S, S) -> (B, 2) x, y
        w = x.sum(1)  # (B, S, S)
        return (
            torch.stack([(w * lin).sum((1, 2)), (w * lin[:, None]).sum((1, 2))], -1)
            / w.sum((1, 2))[:, None]
        )

    d = centroid(image[:, 3:]) - centroid(image[:, :3])  # (B, 2)
    raw = torch.zeros(B, 9, dtype=image.dtype)
    # A rotation driven by the motion, as a mirror changes it: M_02 goes with x and M_12
    # with y (a turn about the camera's y axis for x motion, about x for y motion).
    raw[:, 2], raw[:, 5] = d[:, 0], d[:, 1]
    return {
        "centre": d,
        "size": torch.ones(B, 2),
        "trans": torch.cat([d, torch.full((B, 1), 0.3)], 1),
        "rot_raw": raw,
        "R_delta": rotation_from_raw(raw),
    }


def _pairs(B: int = 8, S: int = 32) -> torch.Tensor:
    """(B, 6, S, S) a blob at t-1 and the same blob moved by a per-pair (dx, dy) at t."""
    g = torch.Generator().manual_seed(0)
    yy, xx = torch.meshgrid(torch.arange(S), torch.arange(S), indexing="ij")
    c0 = torch.randint(10, 22, (B, 2), generator=g).float()
    dc = torch.randint(-4, 5, (B, 2), generator=g).float()

    def blob(c):
        r2 = (xx[None] - c[:, 0, None, None]) ** 2 + (yy[None] - c[:, 1, None, None]) ** 2
        return torch.exp(-r2 / 8.0)[:, None].expand(B, 3, S, S)

    return torch.cat([blob(c0), blob(c0 + dc)], 1)


def test_mirrored_pairs_mirrored_back_give_the_pairs_own_outputs():
    """An equivariant motion reader run on mirrored pairs, its outputs mirrored back, gives
    what it gives on the pairs themselves: box centre, translation and rotation."""
    image = _pairs()
    plain = _centroid_tracker(image)
    signs = torch.tensor([[1, 1], [-1, 1], [1, -1], [-1, -1]] * 2, dtype=torch.float32)
    back = unflip_outputs(_centroid_tracker(flip_images(image, signs)), signs)
    assert plain["trans"][:, :2].abs().max() > 0.05  # the pairs move
    for k in ("centre", "size", "trans", "R_delta", "rot_raw"):
        torch.testing.assert_close(back[k], plain[k], atol=1e-5, rtol=0)
    # The mirrored-back rotation is still the rotation of the mirrored-back raw output.
    torch.testing.assert_close(
        rotation_from_raw(back["rot_raw"]), back["R_delta"], atol=1e-6, rtol=0
    )


def test_unmirrored_outputs_would_have_the_wrong_sign():
    """Without mirroring back, a pair mirrored left-right reads the opposite x motion."""
    image = _pairs()
    signs = torch.tensor([[-1.0, 1.0]]).expand(8, 2)
    plain = _centroid_tracker(image)["trans"]
    raw = _centroid_tracker(flip_images(image, signs))["trans"]
    torch.testing.assert_close(raw[:, 0], -plain[:, 0], atol=1e-5, rtol=0)
    torch.testing.assert_close(raw[:, 1], plain[:, 1], atol=1e-5, rtol=0)


def test_random_flips_draw_every_mirror_from_the_generator():
    signs = random_flips(4000, torch.Generator().manual_seed(0))
    assert signs.shape == (4000, 2) and set(signs.unique().tolist()) == {-1.0, 1.0}
    combos = {tuple(r) for r in signs.tolist()}
    assert len(combos) == 4
    assert abs(float((signs < 0).float().mean()) - 0.5) < 0.03
    again = random_flips(4000, torch.Generator().manual_seed(0))
    assert torch.equal(signs, again)


def test_mirror_averaged_keeps_an_equivariant_reader_and_averages_a_biased_one():
    """An exactly mirror-equivariant reader predicts the same averaged; a reader with a
    bias in x (the same on a pair and its mirror) loses it, the y bias stays."""
    image = _pairs()
    plain = _centroid_tracker(image)
    avg = mirror_averaged(_centroid_tracker)(image)
    for k in ("centre", "size", "trans", "R_delta"):
        torch.testing.assert_close(avg[k], plain[k], atol=1e-5, rtol=0)

    def biased(x):
        out = _centroid_tracker(x)
        return {**out, "trans": out["trans"] + torch.tensor([0.1, 0.05, 0.0])}

    got = mirror_averaged(biased)(image)["trans"]
    torch.testing.assert_close(got[:, 0], plain["trans"][:, 0], atol=1e-5, rtol=0)
    torch.testing.assert_close(got[:, 1], plain["trans"][:, 1] + 0.05, atol=1e-5, rtol=0)


def test_model_mirror_is_how_the_checkpoint_predicts_everywhere(tmp_path):
    """model.mirror travels with the weights: a reloaded network predicts mirror-averaged
    through the tracker's predict function and through the training module in eval mode."""
    from swifttrack.inference.predict import make_predict
    from swifttrack.models import SwiftTrack
    from swifttrack.models.mirror import predictor
    from swifttrack.tracking.io import load_checkpoint

    torch.manual_seed(0)
    net = SwiftTrack("lightflow", 64, width=0.125, fc_dim=32, mirror=True).eval()
    for head in net.heads.values():  # visible outputs, so the two passes differ
        torch.nn.init.normal_(head.weight, std=0.5)
    path = tmp_path / "model.pt"
    torch.save({"config": net.config, "state_dict": net.state_dict()}, path)
    model, _ = load_checkpoint(path)
    assert model.mirror
    x = torch.rand(3, 6, 64, 64)
    single = model(x)
    expected = mirror_averaged(model)(x)
    assert (expected["trans"] - single["trans"]).abs().max() > 1e-4
    for fn in (make_predict(model, "eager", "fp32"), predictor(model)):
        torch.testing.assert_close(fn(x)["trans"], expected["trans"])
    model.mirror = False
    torch.testing.assert_close(make_predict(model, "eager", "fp32")(x)["trans"], single["trans"])


def test_stacked_mirror_runs_both_passes_in_one_call_with_the_same_outputs():
    """stacked=True: one call of batch 2B (eager), the outputs of the two calls of batch B."""
    calls: list[int] = []

    def counted(x):
        calls.append(x.shape[0])
        return _centroid_tracker(x)

    image = _pairs()
    two = mirror_averaged(counted)(image)
    assert calls == [image.shape[0]] * 2
    calls.clear()
    one = mirror_averaged(counted, stacked=True)(image)
    assert calls == [2 * image.shape[0]]
    for k in ("centre", "size", "trans", "rot_raw", "R_delta"):
        torch.testing.assert_close(one[k], two[k], atol=1e-6, rtol=0)


def _reversible_net(mirror: bool):
    from swifttrack.models import SwiftTrack

    torch.manual_seed(0)
    net = SwiftTrack("lightflow", 64, width=0.125, fc_dim=32, mirror=mirror, reverse=True).eval()
    for head in net.heads.values():  # visible outputs, so the passes differ
        torch.nn.init.normal_(head.weight, std=0.5)
    return net


def test_time_reversal_is_antisymmetric_and_holds_a_still_pair_exactly():
    """model.reverse: the pair with its crops swapped predicts the inverse motion (every raw
    output negated, R_delta transposed), and a pair of identical crops predicts no motion at
    all, whatever bias the network has; with the mirror too it runs four passes."""
    from swifttrack.models.mirror import predictor, view_passes, views

    for mirror, passes in ((False, 2), (True, 4)):
        net = _reversible_net(mirror)
        assert len(view_passes(views(net))) == passes
        x = torch.rand(3, 6, 64, 64)
        with torch.no_grad():
            fwd = predictor(net)(x)
            back = predictor(net)(torch.cat([x[:, 3:], x[:, :3]], 1))
            plain = net(x)
            still = predictor(net)(torch.cat([x[:, :3], x[:, :3]], 1))
        assert (fwd["trans"] - plain["trans"]).abs().max() > 1e-3  # it does average
        for k in ("centre", "size", "trans", "rot_raw"):
            torch.testing.assert_close(back[k], -fwd[k])
            assert still[k].abs().max() < 1e-6, k
        torch.testing.assert_close(back["R_delta"], fwd["R_delta"].transpose(-1, -2))
        torch.testing.assert_close(still["R_delta"], torch.eye(3).expand(3, 3, 3))


def test_the_reversal_travels_with_the_checkpoint_into_every_backend(tmp_path):
    """A checkpoint saved with reverse=True predicts reversal-averaged through the compiled
    graph and ONNX Runtime as through eager; a checkpoint saved before the key existed
    loads with it off."""
    from swifttrack.inference import EAGER, Combination, build
    from swifttrack.inference.graph import _Graph, outputs
    from swifttrack.inference.specialise import specialise
    from swifttrack.models.mirror import predictor, views
    from swifttrack.tracking.io import load_checkpoint

    net = _reversible_net(True)
    path = tmp_path / "model.pt"
    torch.save({"config": net.config, "state_dict": net.state_dict()}, path)
    model, _ = load_checkpoint(path)
    assert views(model) == ("mirror", "reverse")
    x = torch.rand(2, 6, 64, 64)
    with torch.no_grad():
        ref = predictor(model)(x)
        graph = outputs(*_Graph(specialise(model), torch.float32, views(model)).eval()(x))
        eager = build(model, EAGER, mirror=views(model))(x)
        onnx = build(model, Combination("onnx", "fp32"), tmp_path, mirror=views(model))(x)
    for out in (graph, eager, onnx):
        for k in ("centre", "size", "trans", "R_delta"):
            torch.testing.assert_close(out[k], ref[k], atol=1e-5, rtol=1e-4)
    old = dict(net.config)
    old.pop("reverse")
    torch.save({"config": old, "state_dict": net.state_dict()}, path)
    assert views(load_checkpoint(path)[0]) == ("mirror",)


def test_a_view_that_is_not_a_bool_fails_naming_its_key():
    """model.reverse=3 (or model.mirror) is an impossible value, not a truthy one."""
    import pytest

    from swifttrack.models import MODELS

    for key in ("mirror", "reverse"):
        node = {"name": "compact", "width": 0.125, "fc_dim": 32, key: 3}
        with pytest.raises(ValueError, match=f"config key 'model.{key}' must be true or false"):
            MODELS.from_config(node, "lightflow", 64)
