"""BOP data: reader/writer, the YCB-Video objects, the synthetic YCB-like generator.

The package re-exports the public names of :mod:`~swifttrack.data.bop`,
:mod:`~swifttrack.data.synthetic` and :mod:`~swifttrack.data.ycbv` (each module's
``__all__``: one list per module).
"""

from swifttrack.data import bop, synthetic, ycbv
from swifttrack.data.bop import *  # noqa: F403
from swifttrack.data.synthetic import *  # noqa: F403
from swifttrack.data.ycbv import *  # noqa: F403

__all__ = [*bop.__all__, *synthetic.__all__, *ycbv.__all__]
