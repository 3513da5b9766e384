"""Tracking I/O: BOP results CSV (read with line-numbered errors, write) and checkpoints.

BOP results CSV (the format GDR-Net and other BOP methods write; bop_toolkit scores it)::

    scene_id,im_id,obj_id,score,R,t,time
    1,0,3,0.93,r11 r12 r13 r21 r22 r23 r31 r32 r33,tx ty tz,0.0144

``R`` row-major model-to-camera rotation, ``t`` model-to-camera translation in mm,
``time`` seconds (-1 if unknown).
"""

from __future__ import annotations

import csv
import logging
import os
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

log = logging.getLogger(__name__)

RESULTS_HEADER: tuple[str, ...] = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


class ResultsFormatError(ValueError):
    """A malformed BOP results CSV; the message names the file and the line."""


@dataclass(frozen=True)
class PoseResult:
    """One row of a BOP results CSV.

    Attributes:
        scene_id, im_id, obj_id: BOP ids.
        score: confidence.
        R_m2c: (3, 3) float64 rotation, model to camera.
        t_m2c: (3,) float64 translation, model to camera, mm.
        time_s: run time, s (-1 if unknown).
        line: 1-based line number in the file it was read from (0 when not read).
    """

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R_m2c: np.ndarray
    t_m2c: np.ndarray
    time_s: float = -1.0
    line: int = 0


def _floats(text: str, n: int, path: Path, line: int, name: str) -> np.ndarray:
    parts = text.split()
    if len(parts) != n:
        raise ResultsFormatError(
            f"{path}:{line}: column {name!r} needs {n} space-separated numbers, "
            f"but got {len(parts)}: {text!r}."
        )
    try:
        v = np.array([float(p) for p in parts], dtype=np.float64)
    except ValueError:
        raise ResultsFormatError(
            f"{path}:{line}: column {name!r} must hold numbers, but got {text!r}."
        ) from None
    if not np.isfinite(v).all():
        raise ResultsFormatError(f"{path}:{line}: column {name!r} is not finite: {text!r}.")
    return v


def _int(text: str, path: Path, line: int, name: str) -> int:
    try:
        return int(text.strip())
    except ValueError:
        raise ResultsFormatError(
            f"{path}:{line}: column {name!r} must be an integer, but got {text!r}."
        ) from None


def read_bop_results(path: Path | str) -> list[PoseResult]:
    """Read a BOP results CSV.

    Args:
        path: the CSV (a header line ``scene_id,im_id,obj_id,score,R,t,time`` is required).

    Returns:
        the rows in file order, each with its line number.

    Raises:
        FileNotFoundError: no such file.
        ResultsFormatError: a wrong header, or a row with the wrong number of columns,
            a non-numeric id or score, ``R`` without 9 numbers, ``t`` without 3 (the
            message names the file, the line and the column).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: BOP results CSV not found.")
    rows: list[PoseResult] = []
    with path.open(newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None or tuple(h.strip() for h in header) != RESULTS_HEADER:
            raise ResultsFormatError(
                f"{path}:1: expected the header {','.join(RESULTS_HEADER)!r}, but got "
                f"{','.join(header or [])!r}."
            )
        for rec in reader:
            line = reader.line_num
            if not rec or all(not c.strip() for c in rec):
                continue
            if len(rec) != len(RESULTS_HEADER):
                raise ResultsFormatError(
                    f"{path}:{line}: expected {len(RESULTS_HEADER)} columns "
                    f"({','.join(RESULTS_HEADER)}), but got {len(rec)}."
                )
            scene_id = _int(rec[0], path, line, "scene_id")
            im_id = _int(rec[1], path, line, "im_id")
            obj_id = _int(rec[2], path, line, "obj_id")
            score = float(_floats(rec[3], 1, path, line, "score")[0])
            R = _floats(rec[4], 9, path, line, "R").reshape(3, 3)
            t = _floats(rec[5], 3, path, line, "t")
            time_s = float(_floats(rec[6], 1, path, line, "time")[0])
            rows.append(PoseResult(scene_id, im_id, obj_id, score, R, t, time_s, line))
    return rows


def _nums(v: np.ndarray) -> str:
    return " ".join(f"{float(x):.6f}" for x in np.asarray(v).reshape(-1))


def write_bop_results(path: Path | str, rows: Iterable[PoseResult]) -> Path:
    """Write a BOP results CSV (atomically: a temporary file renamed into place).

    Args:
        path: destination.
        rows: the results; ``R_m2c`` (3, 3), ``t_m2c`` (3,) mm, ``time_s`` s.

    Returns:
        the path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(RESULTS_HEADER)
            for r in rows:
                w.writerow(
                    [
                        int(r.scene_id),
                        int(r.im_id),
                        int(r.obj_id),
                        f"{float(r.score):.6f}",
                        _nums(r.R_m2c),
                        _nums(r.t_m2c),
                        f"{float(r.time_s):.6f}",
                    ]
                )
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def resolve_checkpoint(spec: str | Path, tracking_uri: str | None = None) -> Path:
    """The local path of a trained ``model.pt``.

    Args:
        spec: a path to ``model.pt``, or an MLflow run id whose artifact ``model/model.pt``
            is downloaded (to a temporary folder).
        tracking_uri: the MLflow tracking URI; None = ``MLFLOW_TRACKING_URI`` or
            ``sqlite:///outputs/mlflow.db``.

    Raises:
        FileNotFoundError: neither an existing file nor a run with that artifact.
    """
    p = Path(str(spec)).expanduser()
    if p.is_file():
        return p
    if p.suffix == ".pt" or "/" in str(spec):
        raise FileNotFoundError(f"{p}: checkpoint not found (expected model.pt or a run id).")
    from mlflow.tracking import MlflowClient

    uri = tracking_uri or os.environ.get("MLFLOW_TRACKING_URI") or "sqlite:///outputs/mlflow.db"
    client = MlflowClient(tracking_uri=uri)
    dst = Path(tempfile.mkdtemp(prefix=f"swifttrack_{spec}_"))
    try:
        local = client.download_artifacts(str(spec), "model/model.pt", str(dst))
    except Exception as err:
        raise FileNotFoundError(
            f"{spec!r} is not a file and MLflow run {spec!r} at {uri} has no artifact "
            f"'model/model.pt': {err}"
        ) from err
    return Path(local)


def load_checkpoint(
    spec: str | Path, tracking_uri: str | None = None, map_location: str = "cpu"
) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Build the trained SwiftTrack network from a ``model.pt`` (path or MLflow run id).

    Returns:
        ``(model in eval mode, meta)``; meta has ``input_size``, ``enlarge``, ``config``,
        ``path``, the ``data`` group and ``dataset_root`` it was trained on (None in a
        file written before they were stored) and ``lost_detector`` (its
        :class:`~swifttrack.models.lost.LostDetector`, or None).
    """
    from swifttrack.models import SwiftTrack

    path = resolve_checkpoint(spec, tracking_uri)
    ckpt = torch.load(path, map_location=map_location, weights_only=False)
    for key in ("config", "state_dict"):
        if key not in ckpt:
            raise ValueError(f"{path}: not a SwiftTrack model.pt (missing key {key!r}).")
    config = dict(ckpt["config"])
    backbone = config.pop("backbone")
    input_size = config.pop("input_size")
    model = SwiftTrack(backbone, input_size, **config)
    model.load_state_dict(ckpt["state_dict"])
    model.eval()
    detector = None
    if "lost_detector" in ckpt:
        from swifttrack.models.lost import LostDetector

        detector = LostDetector(**ckpt["lost_detector"]["config"])
        detector.load_state_dict(ckpt["lost_detector"]["state_dict"])
        detector.eval()
    meta = {
        "input_size": int(ckpt.get("input_size", input_size)),
        "enlarge": float(ckpt.get("enlarge", 0.5)),
        "config": ckpt["config"],
        "path": str(path),
        "data": ckpt.get("data"),  # the training config's data group (None: older files)
        "dataset_root": ckpt.get("dataset_root"),
        "lost_detector": detector,  # a LostDetector, or None (none trained, older files)
    }
    log.info("loaded %s (%s@%d)", path, backbone, input_size)
    return model, meta
