"""List the caches a run reads, with their sizes, and remove the superseded ones.

    python -m swifttrack.training.caches            # list
    python -m swifttrack.training.caches --remove   # remove what is superseded

A cache is superseded when nothing can read it again:

- a dataset's context-crop folder (``<paths.cache_dir>/<dataset>_<fingerprint>/``) whose
  dataset has changed since (its recorded root's fingerprint is another) or is gone;
- a pretrained trunk (``<paths.data_dir>/pretrain/*.pt``) built by an older generator or
  objective (its key can never be asked for again), or unreadable.

A folder whose origin is not recorded (built before that was) is listed as unknown and kept;
so are datasets, shipped trunks and compiled inference packages. Every dataset change
otherwise leaves its previous folder behind.
"""

from __future__ import annotations

import argparse
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import torch

from swifttrack.data.motion import GENERATOR_VERSION
from swifttrack.training import pretrain
from swifttrack.training.data import CACHE_SOURCE, DIGEST_MEMO, dataset_fingerprint


@dataclass(frozen=True)
class Entry:
    """One cache: its path, size (bytes), status (``current``, ``superseded``, ``unknown``)
    and why."""

    path: Path
    bytes: int
    status: str
    why: str


def _size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def context_caches(cache_dir: Path) -> list[Entry]:
    """The dataset cache folders under ``cache_dir`` and whether each is current."""
    out = []
    memo = cache_dir / DIGEST_MEMO
    for folder in sorted(p for p in cache_dir.glob("*_*") if p.is_dir() and p.name != "aoti"):
        source = folder / CACHE_SOURCE
        if not source.is_file():
            out.append(Entry(folder, _size(folder), "unknown", "origin not recorded"))
            continue
        rec = json.loads(source.read_text())
        root = Path(rec["root"])
        if not root.is_dir():
            status, why = "superseded", f"its dataset {root} is gone"
        elif dataset_fingerprint(root, memo) != rec["fingerprint"]:
            status, why = "superseded", f"{root} changed since"
        else:
            status, why = "current", str(root)
        out.append(Entry(folder, _size(folder), status, why))
    return out


def trunk_caches(pretrain_dir: Path) -> list[Entry]:
    """The pretrained trunks under ``pretrain_dir`` and whether each can still be asked for."""
    out = []
    for path in sorted(pretrain_dir.glob("*.pt")):
        try:
            key = torch.load(path, map_location="cpu", weights_only=True)["settings"]
        except Exception:  # noqa: BLE001 - damaged: never read again
            out.append(Entry(path, _size(path), "superseded", "unreadable"))
            continue
        old = (
            key.get("objective") != pretrain.OBJECTIVE_VERSION
            or key.get("motion", {}).get("version") != GENERATOR_VERSION
        )
        why = "built by an older generator or objective" if old else key["backbone"]
        out.append(Entry(path, _size(path), "superseded" if old else "current", why))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m swifttrack.training.caches",
                                 description=__doc__.split("\n")[0])  # fmt: skip
    ap.add_argument("--remove", action="store_true", help="remove the superseded caches")
    ap.add_argument("--cache-dir", type=Path, default=None, help="default: paths.cache_dir")
    ap.add_argument("--data-dir", type=Path, default=None, help="default: paths.data_dir")
    args = ap.parse_args(argv)
    cfg = pretrain._compose([])
    cache_dir = args.cache_dir or Path(cfg.paths.cache_dir)
    data_dir = args.data_dir or Path(cfg.paths.data_dir)
    entries = context_caches(cache_dir) + trunk_caches(data_dir / "pretrain")
    freed = 0
    for e in entries:
        print(f"{e.status:10s} {e.bytes / 1e6:9.1f} MB  {e.path}  ({e.why})")
        if args.remove and e.status == "superseded":
            shutil.rmtree(e.path) if e.path.is_dir() else e.path.unlink()
            freed += e.bytes
    stale = sum(e.bytes for e in entries if e.status == "superseded")
    if args.remove:
        print(f"removed {freed / 1e6:.1f} MB of superseded caches")
    else:
        print(f"{stale / 1e6:.1f} MB superseded" + (" (--remove frees it)" if stale else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
