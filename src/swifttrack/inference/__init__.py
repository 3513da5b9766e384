"""How a trained network runs fast: specialising, compiling, quantising, calibrating, and
``auto``, which picks per machine and checkpoint.

Two keys (``conf/inference``): ``backend`` (:data:`BACKENDS`: eager | compile | aoti) and
``weights`` (:data:`WEIGHTS`: fp32 | bf16 | int8 | w8a8), each also ``auto``; the pairs
offered are :data:`COMBINATIONS`. Tracking and the video evaluation call
:func:`make_predict` / :func:`predict_from_config`, and nothing else of this package.

Imports run one way: this package reads ``models`` (and ``geometry``); ``tracking`` and
``training`` read it.
"""

from swifttrack.inference.auto import AutoChoice, AutoInference, auto_inference, choose
from swifttrack.inference.calibration import (
    CALIBRATION_BATCH,
    CALIBRATION_PAIRS,
    CALIBRATION_SCENES,
    CalibrationSource,
)
from swifttrack.inference.compiled import CODE_HASH, FastInference, fast_inference
from swifttrack.inference.cpu import CpuInfo, cpu_info
from swifttrack.inference.eager import InferenceFn, export_inference
from swifttrack.inference.predict import build, make_predict, predict_from_config
from swifttrack.inference.settings import (
    ALIASES,
    AUTO,
    BACKENDS,
    COMBINATIONS,
    DROPPED,
    EAGER,
    TOLERANCE,
    WEIGHTS,
    Combination,
)
from swifttrack.inference.specialise import SpecialisedSwiftTrack, specialise

__all__ = [
    "ALIASES",
    "AUTO",
    "BACKENDS",
    "CALIBRATION_BATCH",
    "CALIBRATION_PAIRS",
    "CALIBRATION_SCENES",
    "CODE_HASH",
    "COMBINATIONS",
    "DROPPED",
    "EAGER",
    "TOLERANCE",
    "WEIGHTS",
    "AutoChoice",
    "AutoInference",
    "CalibrationSource",
    "Combination",
    "CpuInfo",
    "FastInference",
    "InferenceFn",
    "SpecialisedSwiftTrack",
    "auto_inference",
    "build",
    "choose",
    "cpu_info",
    "export_inference",
    "fast_inference",
    "make_predict",
    "predict_from_config",
    "specialise",
]
