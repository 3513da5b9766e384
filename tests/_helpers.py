"""Set-up shared by the test files: the real config composed, isolated environments, and
the project's scripts run in a subprocess.

Imported by ``conftest.py`` (its fixtures) and by the test files (``from _helpers import ...``;
pytest puts ``tests/`` on ``sys.path``).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

import swifttrack.config  # noqa: F401  (resolvers)

#: The project's root folder (the parent of ``tests/``).
ROOT = Path(__file__).resolve().parents[1]
#: The Hydra config folder, as ``initialize_config_dir`` wants it.
CONF = str(ROOT / "conf")
#: The training entry.
TRAIN = ROOT / "src" / "train.py"
#: Seconds a subprocess of the toy sweeps may take: sized for the slowest CPU seen (2 cores
#: of an AVX2-only EPYC, where two joblib workers take over a minute to import the stack),
#: not the clock of the machine a test was written on. A clock is only a safety cap here.
SUBPROCESS_TIMEOUT_S = 600


def compose_train(*overrides: str, hydra: bool = False):
    """The real ``train`` config composed with ``overrides`` (with ``hydra`` if asked)."""
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("train", overrides=list(overrides), return_hydra_config=hydra)


def smoke_cfg(dataset_root: Path, *overrides: str):
    """The ``train`` config shrunk by ``debug=smoke`` on ``dataset_root``, no video evaluation."""
    return compose_train(
        "debug=smoke", f"data.root={dataset_root}", "evaluation.propagation=false", *overrides
    )


def clean_env(**extra: str) -> dict[str, str]:
    """This process's environment for a subprocess, without an MLflow server of the
    developer's (``MLFLOW_TRACKING_URI`` removed), ``extra`` added."""
    env = {**os.environ, **extra}
    env.pop("MLFLOW_TRACKING_URI", None)
    return env


def isolated_env(
    tmp_path: Path, outputs: str = "outputs", data: str = "data", **extra: str
) -> dict[str, str]:
    """:func:`clean_env` with the outputs and data folders under ``tmp_path``."""
    return clean_env(
        SWIFTTRACK_OUTPUTS=str(tmp_path / outputs), SWIFTTRACK_DATA=str(tmp_path / data), **extra
    )


def isolate(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, outputs: str = "outputs", data: str = "data"
) -> Path:
    """The same isolation for this process (undone after the test); returns the outputs folder."""
    monkeypatch.setenv("SWIFTTRACK_OUTPUTS", str(tmp_path / outputs))
    monkeypatch.setenv("SWIFTTRACK_DATA", str(tmp_path / data))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return tmp_path / outputs


def run_python(
    script: Path | str, *args: str, timeout: float, cwd: Path | None = None, env=None
) -> subprocess.CompletedProcess:
    """Run ``python script args...`` with this interpreter; output captured as text."""
    return subprocess.run(
        [sys.executable, str(script), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
