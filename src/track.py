"""Track a video: ``python src/track.py checkpoint=<model.pt | MLflow run id> [...]``.

A thin Hydra entry: compose ``conf/track.yaml``, call
:func:`swifttrack.tracking.pipeline.run_tracking`, return the mean IoU (%). A bad input (a
``ValueError`` such as a ``BopFormatError``, a missing file) prints one line, ``Error:
<message>``, and exits 1 (the traceback with ``HYDRA_FULL_ERROR=1``): :mod:`swifttrack.cli`.
"""

from pathlib import Path

import hydra
from omegaconf import DictConfig

import swifttrack.config  # noqa: F401  (registers the ${swifttrack_*:} resolvers)


@hydra.main(version_base="1.3", config_path="../conf", config_name="track")
def main(cfg: DictConfig) -> float:
    from hydra.core.hydra_config import HydraConfig

    from swifttrack.cli import one_line_errors, quiet_logs
    from swifttrack.tracking.pipeline import run_tracking

    quiet_logs()
    hydra_cfg = HydraConfig.get()
    out_dir = Path(cfg.output_dir or hydra_cfg.runtime.output_dir)
    # The checkpoint's dataset unless the command line names one.
    told = [o for o in hydra_cfg.overrides.task if o.lstrip("+~").startswith(DATA_KEYS)]
    with one_line_errors(ValueError, FileNotFoundError):
        return run_tracking(cfg, out_dir, follow=not told)["iou"]


#: Overrides that choose track's dataset (otherwise the checkpoint's).
DATA_KEYS = ("dataset_root=", "data=", "data.")


if __name__ == "__main__":
    main()
