"""What ``auto``'s caches are keyed by and its timings cache: the checkpoint's and the
architecture's hashes, the choice's key (CPU model and flags, torch and threads, checkpoint,
batch sizes, request, mirror, compiled code, and the rule ``auto`` chooses by), and
``{pair: {batch: ms}}`` timings kept by architecture; every file written atomically. The
choice itself: :mod:`.auto`."""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path

import torch

from swifttrack.inference.cpu import CpuInfo

log = logging.getLogger(__name__)

#: sha256 of ``auto.py``, which decides what a choice is (its tolerance check, its target):
#: a choice cached under another rule is measured again (a timing is not: timings do not
#: depend on the rule).
RULE_HASH = hashlib.sha256(Path(__file__).with_name("auto.py").read_bytes()).hexdigest()[:8]


def checkpoint_hash(model: torch.nn.Module) -> str:
    """sha256 over the architecture and every parameter / buffer's bytes (16 hex digits)."""
    from swifttrack.inference.compiled import _weights_hash

    return _weights_hash(model)


def architecture_hash(model: torch.nn.Module) -> str:
    """sha256 over the network's config and its parameters' and buffers' names, shapes and
    dtypes, not their values (16 hex digits): what its speed depends on."""
    parts = [json.dumps(getattr(model, "config", type(model).__name__), sort_keys=True)]
    for name, t in [*model.named_parameters(), *model.named_buffers()]:
        parts.append(f"{name}:{tuple(t.shape)}:{t.dtype}")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


def timing_key(key: dict, model: torch.nn.Module) -> dict:
    """A choice's ``cache_key`` with the architecture in place of the checkpoint: what the
    cached timings depend on."""
    return {**{k: v for k, v in key.items() if k not in ("checkpoint", "rule")},
            "architecture": architecture_hash(model)}  # fmt: skip


def cache_key(
    model: torch.nn.Module, batch_sizes: Sequence[int], request: tuple[str, str],
    cpu: CpuInfo,
) -> dict:  # fmt: skip
    """What a cached choice depends on (the JSON file is named by its hash)."""
    from swifttrack.inference.compiled import CODE_HASH

    return {
        "cpu": cpu.model,
        "flags": hashlib.sha256(" ".join(sorted(cpu.flags)).encode()).hexdigest()[:16],
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "checkpoint": checkpoint_hash(model),
        "batch_sizes": sorted(set(int(b) for b in batch_sizes)),
        "request": list(request),
        "mirror": bool(getattr(model, "mirror", False)),
        **({"reverse": True} if getattr(model, "reverse", False) else {}),  # old keys unchanged
        "code": CODE_HASH,
        "rule": RULE_HASH,
    }


def _cache_path(auto_dir: Path, key: dict, prefix: str = "auto") -> Path:
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return Path(auto_dir) / f"{prefix}_{digest}.json"


def load_timings(auto_dir: Path | None, key: dict) -> dict[str, dict[int, float]] | None:
    """The cached ``{pair label: {batch size: median ms}}`` for a :func:`timing_key`, or
    None (absent, unreadable or of another key)."""
    if auto_dir is None:
        return None
    path = _cache_path(auto_dir, key, "timings")
    try:
        d = json.loads(path.read_text())
        if d.get("key") == key:
            return {k: {int(b): float(v) for b, v in t.items()} for k, t in d["ms"].items()}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as err:
        if path.exists():
            log.warning("auto: ignoring the unreadable timings %s (%s)", path, err)
    return None


def save_timings(auto_dir: Path | None, key: dict, ms: dict[str, dict[int, float]]) -> None:
    """Write measured timings atomically under their :func:`timing_key`."""
    if auto_dir is not None and ms:
        _write_json(_cache_path(auto_dir, key, "timings"), {"key": key, "ms": ms})


def _write_json(path: Path, payload: dict) -> Path:
    """Write ``payload`` to ``path`` atomically (a concurrent process reads all or nothing)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(payload, indent=1))
    os.replace(tmp, path)
    return path
