"""Search path plugin: the top-level ``sweeps/`` folder becomes the ``sweeps`` config group."""

from __future__ import annotations

from pathlib import Path

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

#: The directory holding ``hydra_plugins/`` (the project root in a source checkout).
PROJECT_ROOT = Path(__file__).resolve().parents[2]
#: A folder whose one entry is ``sweeps``, a link to ``<project root>/sweeps``: the search
#: path's root. (The project root itself made ``--help`` walk every folder of the checkout,
#: ``.venv``, ``data`` and ``outputs`` included, and list ``conf/*`` twice.)
SEARCH_ROOT = Path(__file__).resolve().parent / "searchroot"


class SwiftTrackSearchPathPlugin(SearchPathPlugin):
    """Append ``file://<SEARCH_ROOT>`` so that ``sweeps=NAME`` resolves ``sweeps/NAME.yaml``.

    Only added when ``<project root>/sweeps`` exists (not in a wheel install).
    """

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        if (PROJECT_ROOT / "sweeps").is_dir() and (SEARCH_ROOT / "sweeps").is_dir():
            search_path.append(provider="swifttrack-sweeps", path=f"file://{SEARCH_ROOT}")
