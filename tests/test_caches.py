"""Caches built from a BOP dataset: nothing partial left by a failure, nothing stale reused."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

from swifttrack.data.bop import BopDataset, BopFormatError
from swifttrack.data.pairs import ContextCache, build_pairs
from swifttrack.training.run import dataset_fingerprint
from test_bop import _make_dataset


@pytest.fixture()
def ds_root(tmp_path: Path) -> Path:
    return _make_dataset(tmp_path / "ds")


def _context(root: Path, path: Path) -> ContextCache:
    ds = BopDataset.open(root, "test", load_points=False)
    pairs = build_pairs(ds, 1, min_visib=0.0)
    return ContextCache.build(
        ds, pairs, context_scale=2.0, resolution=16, path=path, progress=False
    )


def _replace_image(path: Path, rgb_value: tuple[int, int, int]) -> None:
    """Overwrite an image with a uniform one and move its mtime on by a second."""
    st = path.stat()
    img = np.empty((480, 640, 3), np.uint8)
    img[:] = rgb_value[::-1]  # BGR on disk
    assert cv2.imwrite(str(path), img)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))


@pytest.mark.parametrize("garbage", [b"not an image at all", "truncated"])
def test_corrupt_image_fails_naming_it_and_leaves_no_partial_cache(
    ds_root: Path, tmp_path: Path, garbage
):
    image = ds_root / "test" / "000001" / "rgb" / "000001.png"
    data = image.read_bytes()
    image.write_bytes(data[: len(data) // 2] if garbage == "truncated" else garbage)
    cache_dir = tmp_path / "cache"
    with pytest.raises(BopFormatError, match="000001.png: unreadable image"):
        _context(ds_root, cache_dir / "context.npy")
    # Only the images' digest memo (complete by construction), no part of a cache.
    assert sorted(p.name for p in cache_dir.iterdir()) == [".digests.json"]


def test_truncated_jpeg_is_rejected(tmp_path: Path):
    root = _make_dataset(tmp_path / "ds", ext=".jpg")
    image = root / "test" / "000001" / "rgb" / "000000.jpg"
    image.write_bytes(image.read_bytes()[:-600])  # cv2 would decode it with grey fill
    s = BopDataset.open(root, "test", load_points=False).scenes[0]
    with pytest.raises(BopFormatError, match="000000.jpg: unreadable image.*truncated"):
        s.load_rgb(0)
    assert s.load_rgb(1).shape == (480, 640, 3)


def test_a_jpeg_corrupt_mid_file_is_rejected_naming_it(tmp_path: Path):
    root = _make_dataset(tmp_path / "ds", ext=".jpg")
    image = root / "test" / "000001" / "rgb" / "000000.jpg"
    data = bytearray(image.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 200] = np.random.default_rng(0).integers(0, 255, 200, np.uint8).tobytes()
    image.write_bytes(bytes(data))  # cv2 decodes it, libjpeg only warns on stderr
    s = BopDataset.open(root, "test", load_points=False).scenes[0]
    with pytest.raises(BopFormatError, match="000000.jpg: corrupt image.*Corrupt JPEG data"):
        s.load_rgb(0)
    assert s.load_rgb(1).shape == (480, 640, 3)  # the clean one decodes, stderr restored


def test_an_image_replaced_with_the_same_size_and_mtime_rebuilds_the_cache(
    ds_root: Path, tmp_path: Path
):
    path = tmp_path / "cache" / "context.npy"
    before = _context(ds_root, path).data
    image = ds_root / "test" / "000001" / "rgb" / "000001.png"
    st, old = image.stat(), image.read_bytes()
    img = np.zeros((480, 640, 3), np.uint8)
    img[..., 1] = 90  # BGR: green
    ok, enc = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    new = enc.tobytes()
    assert ok and len(new) <= len(old)
    image.write_bytes(new + b"\0" * (len(old) - len(new)))  # decoders stop at IEND
    os.utime(image, ns=(st.st_atime_ns, st.st_mtime_ns))  # mtime set back
    assert (image.stat().st_size, image.stat().st_mtime_ns) == (st.st_size, st.st_mtime_ns)
    after = _context(ds_root, path).data
    assert before[0, 3].max() == 200 and after[0, 3].max() == 0 and after[0, 4].max() == 90


def test_replaced_image_rebuilds_the_context_cache(ds_root: Path, tmp_path: Path):
    path = tmp_path / "cache" / "context.npy"
    before = _context(ds_root, path).data
    assert before[0, 0].max() == before[0, 3].max() == 200  # red, frame t-1 and t
    _replace_image(ds_root / "test" / "000001" / "rgb" / "000001.png", (0, 90, 0))
    after = _context(ds_root, path).data
    assert after[0, 0].max() == 200 and after[0, 3].max() == 0 and after[0, 4].max() == 90
    assert sorted(p.name for p in path.parent.iterdir()) == [
        ".digests.json",
        "context.npy",
        "context.npy.sources.json",
    ]
    again = _context(ds_root, path)  # unchanged images: reused, not rebuilt
    np.testing.assert_array_equal(again.data, after)


def test_dataset_fingerprint_covers_the_content_of_images_and_models(ds_root: Path, tmp_path):
    memo = tmp_path / "digests.json"
    first = dataset_fingerprint(ds_root, memo)
    assert dataset_fingerprint(ds_root, memo) == first == dataset_fingerprint(ds_root)
    _replace_image(ds_root / "test" / "000001" / "rgb" / "000000.png", (10, 20, 30))
    second = dataset_fingerprint(ds_root, memo)
    assert second != first
    ply = ds_root / "models" / "obj_000001.ply"
    st = ply.stat()
    os.utime(ply, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    assert dataset_fingerprint(ds_root, memo) == second  # a touch is not a change of content
    data = bytearray(ply.read_bytes())
    data[-5] ^= 1  # one bit of the last face: the same size
    ply.write_bytes(bytes(data))
    os.utime(ply, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert dataset_fingerprint(ds_root, memo) != second


def test_caches_of_several_gaps_decode_each_frame_once(
    tiny_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    from swifttrack.data import bop

    ds = BopDataset.open(tiny_dataset, "train", load_points=False)
    sets = [build_pairs(ds, g, min_visib=0.0) for g in (1, 2, 5)]
    decoded: list[tuple[int, int]] = []
    real = bop.BopScene.load_rgb

    def counting(self, f):
        decoded.append((self.scene_id, f))
        return real(self, f)

    monkeypatch.setattr(bop.BopScene, "load_rgb", counting)
    paths = [tmp_path / f"gap{p.gap}.npy" for p in sets]
    many = ContextCache.build_many(
        ds, sets, context_scale=2.0, resolution=16, paths=paths, progress=False
    )
    assert len(decoded) == len(set(decoded))  # one decode per frame for all three caches
    monkeypatch.setattr(bop.BopScene, "load_rgb", real)
    for pairs, cache, path in zip(sets, many, paths):
        alone = ContextCache.build(ds, pairs, context_scale=2.0, resolution=16, progress=False)
        np.testing.assert_array_equal(cache.data, alone.data)  # same crops as one at a time
        assert path.is_file() and path.with_name(path.name + ".sources.json").is_file()


def test_superseded_caches_are_listed_with_their_sizes_and_removed(tiny_dataset, tmp_path, capsys):
    import shutil

    import torch

    from _helpers import smoke_cfg
    from swifttrack.training import caches, pretrain
    from swifttrack.training.run import build_data

    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    cfg = smoke_cfg(root, f"paths.cache_dir={tmp_path / 'cache'}")
    build_data(cfg, progress=False)
    _replace_image(sorted((root / "val").glob("*/rgb/*"))[0], (10, 20, 30))
    build_data(cfg, progress=False)  # a new folder; the first one can never be read again
    trunks = tmp_path / "data" / "pretrain"
    trunks.mkdir(parents=True)
    torch.save({"settings": {"backbone": "flownets", "objective": 1}}, trunks / "old.pt")
    args = ["--cache-dir", str(tmp_path / "cache"), "--data-dir", str(tmp_path / "data")]
    assert caches.main(args) == 0
    listed = capsys.readouterr().out
    assert listed.count("superseded") >= 2 and "changed since" in listed and "current" in listed
    entries = caches.context_caches(tmp_path / "cache")
    old = [e.path for e in entries if e.status == "superseded"]
    new = [e.path for e in entries if e.status == "current"]
    assert len(old) == len(new) == 1 and all(e.bytes > 0 for e in entries)
    assert caches.main([*args, "--remove"]) == 0
    assert not old[0].exists() and new[0].is_dir() and not (trunks / "old.pt").exists()
    assert pretrain.OBJECTIVE_VERSION != 1


def test_parsed_splits_and_pair_sets_are_reused_and_a_damaged_one_is_parsed_again(
    tiny_dataset, tmp_path, monkeypatch, caplog
):
    from _helpers import smoke_cfg
    from swifttrack.training import data as training_data
    from swifttrack.training.run import build_data

    cfg = smoke_cfg(tiny_dataset, f"paths.cache_dir={tmp_path / 'cache'}")
    first = build_data(cfg, progress=False)
    parsed = sorted((tmp_path / "cache").glob("*/parsed/*.pkl"))
    assert {p.name.split("_")[0] for p in parsed} == {"train", "val"}
    assert any("_gap" in p.name for p in parsed) and any("_gap" not in p.name for p in parsed)

    opened: list[str] = []
    real_open = BopDataset.open
    monkeypatch.setattr(
        training_data.BopDataset,
        "open",
        lambda root, split, **kw: opened.append(split) or real_open(root, split, **kw),
    )
    again = build_data(cfg, progress=False)
    assert opened == []  # every split came from its pickle
    assert again.train.pairs.keys == first.train.pairs.keys
    np.testing.assert_array_equal(again.val["s10f"].pairs.t_cur, first.val["s10f"].pairs.t_cur)

    split = next(p for p in parsed if p.name.startswith("train_") and "_gap" not in p.name)
    split.write_bytes(b"not a pickle")
    with caplog.at_level("WARNING"):
        build_data(cfg, progress=False)
    assert opened == [cfg.data.train_split] and "unreadable" in caplog.text
