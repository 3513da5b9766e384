"""Shared pytest fixtures: a tiny synthetic BOP dataset generated once per session, and a
test's outputs and data folders under its ``tmp_path`` (see ``_helpers`` for the rest)."""

from __future__ import annotations

from pathlib import Path

import pytest

from _helpers import isolate
from swifttrack.data.synthetic import SyntheticConfig, generate


@pytest.fixture(scope="session")
def tiny_config() -> SyntheticConfig:
    """The ``tiny`` synthetic preset used by every test."""
    return SyntheticConfig.tiny()


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory, tiny_config: SyntheticConfig) -> Path:
    """Root of the tiny synthetic BOP dataset (train/val/test), generated once."""
    root = tmp_path_factory.mktemp("synthetic") / "tiny"
    return generate(root, tiny_config, progress=False)


@pytest.fixture()
def out_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """``tmp_path/outputs``, this test's outputs folder (data in ``tmp_path/data``, no
    developer's MLflow server): the in-process twin of ``_helpers.isolated_env``."""
    return isolate(monkeypatch, tmp_path)
