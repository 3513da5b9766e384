"""SwiftTrack's Hydra sweeper on Optuna 5 (``hydra/sweeper=swifttrack_optuna``).

Importing this package registers the sweeper config in Hydra's ConfigStore; Hydra discovers
the ``Sweeper`` and ``SearchPathPlugin`` classes by scanning ``hydra_plugins``.
"""

from hydra_plugins.swifttrack_sweeper.config import SwiftTrackOptunaSweeperConf
from hydra_plugins.swifttrack_sweeper.search_space import (
    SearchSpace,
    SearchSpaceError,
    parse_search_space,
)

__all__ = [
    "SearchSpace",
    "SearchSpaceError",
    "SwiftTrackOptunaSweeperConf",
    "parse_search_space",
]
