"""BOP files: reading (bytes, JSON) with early, precise errors, bop_toolkit-style atomic
JSON writing, and the field checks every reader of a BOP file uses.

A :class:`BopFormatError` names the file, the field (e.g.
``scene_gt.json["12"][0]["cam_R_m2c"]``) and what was expected.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

_ORTHO_TOL = 1e-3
"""Largest ``|R R^T - I|`` and ``|det R - 1|`` accepted for a rotation read from a file."""


class BopFormatError(ValueError):
    """A BOP file is missing or malformed; the message names file, field and expectation."""


def _read_bytes(path: Path, missing: str, what: str) -> bytes:
    """The bytes of ``path``, or a BopFormatError: ``"{path}: {missing}."`` where the file
    does not exist, ``"{path}: cannot read {what} (...)."`` where it cannot be read."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise BopFormatError(f"{path}: {missing}.") from None
    except OSError as e:
        raise BopFormatError(f"{path}: cannot read {what} ({e}).") from None


def load_json(path: Path) -> Any:
    """Reads a JSON file.

    Args:
        path: File to read.

    Returns:
        The parsed content.

    Raises:
        BopFormatError: If the file is missing or not valid JSON (with line and column).
    """
    path = Path(path)
    text = _read_bytes(path, "file not found (expected a JSON file)", "file").decode()
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise BopFormatError(
            f"{path}: malformed JSON at line {e.lineno}, column {e.colno}: {e.msg}."
        ) from None


def _fmt_value(v: Any) -> str:
    """Formats one JSON value like bop_toolkit's ``json.dumps(v, sort_keys=True)``."""
    return json.dumps(v, sort_keys=True)


def save_json(path: Path, content: dict | list) -> None:
    """Writes JSON the way bop_toolkit's ``inout.save_json`` does, atomically.

    Dicts are written one key per line (keys sorted, numerically when they are ints);
    lists one element per line. The file is written to a temporary sibling and moved
    into place with ``os.replace``, so readers never see a half-written file.

    Args:
        path: Destination file.
        content: Dict (keys are converted to strings) or list.
    """
    path = Path(path)
    if isinstance(content, dict):
        items = sorted(content.items(), key=lambda kv: (not _is_int(kv[0]), _sort_key(kv[0])))
        lines = [f'  "{k}": {_fmt_value(v)}' for k, v in items]
        text = "{\n" + ",\n".join(lines) + ("\n" if lines else "") + "}"
    elif isinstance(content, list):
        lines = [f"  {_fmt_value(v)}" for v in content]
        text = "[\n" + ",\n".join(lines) + ("\n" if lines else "") + "]"
    else:
        text = _fmt_value(content)
    _atomic_write_text(path, text)


def _is_int(k: Any) -> bool:
    try:
        int(k)
        return True
    except (TypeError, ValueError):
        return False


def _sort_key(k: Any) -> Any:
    return int(k) if _is_int(k) else str(k)


def _atomic_write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _field(container: Any, key: str | int, file: Path, where: str, expected: str) -> Any:
    """Returns ``container[key]`` or raises a BopFormatError naming file and field."""
    if isinstance(container, dict) and str(key) in container:
        return container[str(key)]
    if isinstance(container, list) and isinstance(key, int) and 0 <= key < len(container):
        return container[key]
    raise BopFormatError(
        f"{file.name}{where}: missing field {key!r} (expected {expected}) in {file}."
    )


def _numbers(value: Any, n: int, file: Path, where: str) -> np.ndarray:
    """Converts a JSON list of ``n`` finite numbers to float64, else raises a BopFormatError.

    Python's ``json`` reads ``NaN`` and ``Infinity``; they are rejected here, so no
    non-finite pose, intrinsic or box reaches training.
    """
    if isinstance(value, list) and len(value) == n:
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            arr = None
        if arr is not None and arr.shape == (n,) and np.isfinite(arr).all():
            return arr
        if arr is not None and arr.shape == (n,):
            raise BopFormatError(
                f"{file.name}{where}: expected finite numbers, got {value!r} ({file})."
            )
        got = f"non-numeric values {value!r}"
    elif isinstance(value, list):
        got = f"{len(value)} values"
    else:
        got = type(value).__name__
    raise BopFormatError(f"{file.name}{where}: expected a list of {n} numbers, got {got} ({file}).")


def _where(*keys: str | int) -> str:
    """The JSON path of a field in error messages: ``_where("12", 0)`` is ``["12"][0]``."""
    return "".join(f'["{k}"]' if isinstance(k, str) else f"[{k}]" for k in keys)
