"""The inference settings: how the network runs (``backend``) and how its weights are stored
(``weights``), the two keys of the ``conf/inference`` group, and the one list of each.

Every layer that accepts a setting imports it from here: config validation, the tracker's
:func:`~swifttrack.inference.make_predict`, ``benchmarks/bench_inference.py``. This module
imports nothing from swifttrack (config validation reads it without loading torch).

The two keys are orthogonal, but not every pair is offered: a pair is in
:data:`COMBINATIONS` when some measured case has it win (docs/RESULTS.md, "Inference");
:data:`DROPPED` are the pairs measured and never the fastest, which the benchmark still
times to show why. ``auto`` for either key leaves that key to
:mod:`swifttrack.inference.auto`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any, NamedTuple

log = logging.getLogger(__name__)

AUTO = "auto"
#: ``inference.backend``: eager PyTorch, ``torch.compile`` (inductor), AOTInductor packages,
#: ONNX Runtime (the exported graph).
BACKENDS: tuple[str, ...] = ("eager", "compile", "aoti", "onnx")
#: ``inference.weights``: float32, bfloat16, weight-only int8 in the memory-bound layers,
#: int8 weights and activations (PT2E, calibrated).
WEIGHTS: tuple[str, ...] = ("fp32", "bf16", "int8", "w8a8")


class Combination(NamedTuple):
    """One (backend, weights) pair; ``label`` is how logs, caches and the benchmark name it."""

    backend: str
    weights: str

    @property
    def label(self) -> str:
        """``"<backend>_<weights>"``, e.g. ``aoti_w8a8``."""
        return f"{self.backend}_{self.weights}"


EAGER = Combination("eager", "fp32")
#: The offered pairs (``eager_fp32`` is the reference every other is checked against).
COMBINATIONS: tuple[Combination, ...] = (
    EAGER,
    Combination("compile", "fp32"),
    Combination("aoti", "fp32"),
    Combination("aoti", "bf16"),
    Combination("aoti", "int8"),
    Combination("aoti", "w8a8"),
    Combination("onnx", "fp32"),
    Combination("onnx", "w8a8"),
)
#: The pairs that take tens of seconds each to build (an AOTInductor package, an inductor
#: compile): ``auto`` measures them only where ``inference.backend`` names their backend,
#: since ONNX Runtime beat them on every CPU measured (docs/RESULTS.md, "Inference") and
#: builds in seconds, which keeps auto's first choice within its 30 s.
SLOW_BUILDS: tuple[str, ...] = ("compile", "aoti")
#: Measured and never the fastest (docs/RESULTS.md): bf16 without a compiler (the old
#: ``bf16``) loses to ``aoti_bf16`` everywhere; ``compile_bf16`` (the old ``fast_compile``)
#: is ``aoti_bf16`` plus Dynamo's guards and a Python wrapper per call.
DROPPED: tuple[Combination, ...] = (Combination("eager", "bf16"), Combination("compile", "bf16"))
#: Every pair, offered or dropped, by its label.
_BY_LABEL = {c.label: c for c in (*COMBINATIONS, *DROPPED)}

#: The old one-string ``inference.mode`` / ``evaluation.inference_mode`` values.
ALIASES: dict[str, Combination] = {
    "eager": EAGER,
    "compile": Combination("compile", "fp32"),
    "fast": Combination("aoti", "bf16"),
    "fast_int8": Combination("aoti", "int8"),
    "fast_w8a8": Combination("aoti", "w8a8"),
    "bf16": DROPPED[0],
    "fast_compile": DROPPED[1],
}

#: Max abs difference of the head outputs to eager fp32's, relative to their max magnitude,
#: that a pair may show and still count as correct (bf16 has an 8-bit mantissa; int8 and
#: w8a8 stay within bf16's error on trained models, docs/RESULTS.md).
TOLERANCE: dict[str, float] = {"fp32": 1e-3, "bf16": 5e-2, "int8": 5e-2, "w8a8": 5e-2}


def _message(key: str, what: str, value: object) -> str:
    return (
        f"config key '{key}.{what}' must be {AUTO} or one of "
        f"{BACKENDS if what == 'backend' else WEIGHTS}, but got {value!r} (old "
        f"'{key}.mode' values map to {key}.backend / {key}.weights: "
        + ", ".join(f"{m}={c.label}" for m, c in ALIASES.items())
        + ")."
    )


def from_alias(mode: str, key: str = "inference", mode_key: str | None = None) -> Combination:
    """The (backend, weights) pair of an old ``mode`` string, with a deprecation log line.

    Args:
        mode: the old value.
        key: the node of the new keys (``inference``).
        mode_key: the old key, for messages (default ``<key>.mode``).

    Raises:
        ValueError: an unknown mode, or one whose pair was dropped (the message names the
            new keys and says why).
    """
    mode_key = mode_key or f"{key}.mode"
    if mode not in ALIASES:
        raise ValueError(
            f"config key '{mode_key}' is deprecated and {mode!r} is none of its old values "
            f"{tuple(ALIASES)}; set {key}.backend (auto | {' | '.join(BACKENDS)}) and "
            f"{key}.weights (auto | {' | '.join(WEIGHTS)}) instead."
        )
    pair = ALIASES[mode]
    if pair in DROPPED:
        raise ValueError(
            f"config key '{mode_key}={mode}' ({key}.backend={pair.backend}, "
            f"{key}.weights={pair.weights}) was dropped: it is never the fastest "
            f"(docs/RESULTS.md, Inference); use {key}.backend=auto {key}.weights=auto, or "
            f"aoti / {pair.weights}."
        )
    log.warning(
        "%s=%s is deprecated: it means %s.backend=%s %s.weights=%s.",
        mode_key, mode, key, pair.backend, key, pair.weights,
    )  # fmt: skip
    return pair


def requested(
    backend: str | None = AUTO, weights: str | None = AUTO, mode: str | None = None,
    key: str = "inference", mode_key: str | None = None,
) -> tuple[str, str]:  # fmt: skip
    """The (backend, weights) asked for, each a name or ``auto``, checked.

    Args:
        backend, weights: the two keys (None = ``auto``).
        mode: an old ``mode`` string (alias); it overrides both keys.
        key: the config node, for messages (``inference``).
        mode_key: the old key ``mode`` came from (default ``<key>.mode``).

    Raises:
        ValueError: a bad value, or a fixed pair that is not offered; the message names the
            config key.
    """
    if mode:
        return tuple(from_alias(str(mode), key, mode_key))  # type: ignore[return-value]
    backend, weights = str(backend or AUTO), str(weights or AUTO)
    if backend != AUTO and backend not in BACKENDS:
        raise ValueError(_message(key, "backend", backend))
    if weights != AUTO and weights not in WEIGHTS:
        raise ValueError(_message(key, "weights", weights))
    if AUTO not in (backend, weights) and Combination(backend, weights) not in COMBINATIONS:
        why = "was dropped: never the fastest" if Combination(backend, weights) in DROPPED else (
            "is not offered")  # fmt: skip
        raise ValueError(
            f"config keys '{key}.backend={backend}' with '{key}.weights={weights}': the pair "
            f"{why}; offered: {', '.join(c.label for c in COMBINATIONS)} (or auto)."
        )
    return backend, weights


def matching(backend: str, weights: str) -> list[Combination]:
    """The offered pairs that a request (names or ``auto``) allows, in COMBINATIONS order."""
    return [
        c for c in COMBINATIONS
        if backend in (AUTO, c.backend) and weights in (AUTO, c.weights)
    ]  # fmt: skip


def from_pair(pair: str, key: str = "inference") -> Combination:
    """The offered pair of a ``<backend>_<weights>`` label, the ``<key>.pair`` key (one
    categorical over :data:`COMBINATIONS`: what a study sweeps, so that it never draws a
    pair that is not offered).

    Raises:
        ValueError: ``pair`` is not the label of an offered pair (the message names the key
            and lists the labels).
    """
    c = _BY_LABEL.get(str(pair))
    if c in COMBINATIONS:
        return c
    raise ValueError(
        f"config key '{key}.pair' must be null or one of "
        f"{', '.join(c.label for c in COMBINATIONS)} (the offered <backend>_<weights> pairs; "
        f"auto is the two keys {key}.backend / {key}.weights), but got {pair!r}."
    )


def node_request(get: Callable[[str, Any], Any], key: str = "inference") -> tuple[str, str]:
    """The (backend, weights) of a ``conf/inference`` node, checked: ``pair`` if set, else
    the deprecated ``mode`` if set, else ``backend`` and ``weights`` (absent: eager fp32).

    Args:
        get: the node's ``get`` (``{}.get`` for an absent node).
        key: the node's config path, for messages.
    """
    pair = get("pair", None)
    if pair:
        return tuple(from_pair(str(pair), key))  # type: ignore[return-value]
    mode = get("mode", None)
    return requested(get("backend", "eager"), get("weights", "fp32"), mode, key)


def parse_label(label: str) -> Combination:
    """``"aoti_w8a8"`` -> ``Combination("aoti", "w8a8")`` (offered or dropped pairs).

    Raises:
        ValueError: not the label of an offered or dropped pair.
    """
    if label in _BY_LABEL:
        return _BY_LABEL[label]
    raise ValueError(f"{label!r} is no inference pair; pairs: " + ", ".join(_BY_LABEL))
