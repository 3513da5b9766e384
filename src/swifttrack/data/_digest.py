"""Content digests of a dataset's files, for cache keys: a cache is reused only when the
bytes it was built from are the same, not merely their size and mtime (a file replaced by
one of the same size whose mtime was set back would pass a stat check).

Hashing every image at every run start would cost seconds on the embedded set and minutes
on a real one, so each file's digest is memoised by its full ``stat`` identity (size,
mtime, ctime and inode, all in ns): ``ctime`` moves on every write, rename or ``utime``
and cannot be set back by a user, so a file whose identity is unchanged has the digest it
had. The memo is a JSON file beside the caches (written atomically; any process may
rewrite it, and a lost or damaged memo only costs a re-read). A process keeps the memo it
last read or wrote, reread only when the file's own ``stat`` identity changed, so the many
calls of one run start (the fingerprint, then each context cache's sources) parse it once.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path

#: Bytes read at a time while hashing.
_CHUNK = 1 << 20


def _identity(st: os.stat_result) -> list[int]:
    return [st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino]


#: memo path -> (the memo file's identity when read or written, its entries).
_LOADED: dict[str, tuple[list[int], dict[str, list]]] = {}


def _load_memo(memo: Path) -> dict[str, list]:
    """The memo's entries (empty when it is missing or damaged), parsed once per version."""
    try:
        ident = _identity(os.stat(memo))
    except OSError:
        return {}
    held = _LOADED.get(str(memo))
    if held is not None and held[0] == ident:
        return held[1]
    try:
        known = json.loads(memo.read_text())
    except (OSError, ValueError):  # damaged: rebuilt
        return {}
    known = known if isinstance(known, dict) else {}
    _LOADED[str(memo)] = (ident, known)
    return known


def _hash_file(path: Path) -> str:
    h = hashlib.blake2b(digest_size=16)
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def file_digests(paths: Iterable[Path], memo: Path | None = None) -> list[str]:
    """Content digests (32 hex digits, BLAKE2b) of ``paths``, in order.

    Args:
        paths: files to hash.
        memo: JSON memo of earlier digests by path and ``stat`` identity (created or
            updated; None: every file is read).
    """
    known = dict(_load_memo(memo)) if memo is not None else {}
    out, changed = [], False
    for p in paths:
        key = os.path.abspath(p)  # no symlink resolution: a stat per file is the cost
        ident = _identity(os.stat(p))
        entry = known.get(key)
        if entry is not None and entry[:-1] == ident:
            out.append(entry[-1])
            continue
        digest = _hash_file(Path(p))
        known[key] = [*ident, digest]
        out.append(digest)
        changed = True
    if memo is not None and changed:
        memo.parent.mkdir(parents=True, exist_ok=True)
        tmp = memo.with_name(f".{memo.name}.tmp-{os.getpid()}")
        tmp.write_text(json.dumps(known))
        os.replace(tmp, memo)
        _LOADED[str(memo)] = (_identity(os.stat(memo)), known)
    return out
