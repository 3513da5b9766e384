"""Train SwiftTrack: ``python src/train.py [group=option ...]`` or ``-m`` for sweeps.

A thin Hydra entry: compose the config, call :func:`swifttrack.training.run.train`, return
the configured objective (what the swifttrack_optuna sweeper optimises). An impossible
config value prints one line, ``Error: <message naming the key>``, and exits 1 before a job
starts (the traceback with ``HYDRA_FULL_ERROR=1``): ``hydra.callbacks.validate``,
:mod:`swifttrack.cli`; so does a malformed dataset (``BopFormatError``, naming the file and
field), before its run starts. SIGTERM ends the whole command with status 143.
"""

import sys

import hydra
from omegaconf import DictConfig

import swifttrack.config  # noqa: F401  (registers the ${swifttrack_*:} resolvers)
from swifttrack.training.mlflow_store import RunKilled, StopRequested


@hydra.main(version_base="1.3", config_path="../conf", config_name="train")
def main(cfg: DictConfig) -> float | list[float]:
    from swifttrack.cli import one_line_errors, quiet_logs
    from swifttrack.data.bop import BopFormatError
    from swifttrack.training.run import train

    quiet_logs()
    try:
        with one_line_errors(BopFormatError):  # a data error: one line naming the file
            return train(cfg)
    except RunKilled as err:  # the run is KILLED; a multirun or study starts no other job
        raise StopRequested(str(err)) from err


if __name__ == "__main__":
    try:
        main()
    except (StopRequested, KeyboardInterrupt) as err:
        ctrl_c = isinstance(err, KeyboardInterrupt)
        sys.stderr.write(
            f"Stopped ({'Ctrl-C' if ctrl_c else err}): the current run is marked KILLED and "
            "no further job starts; the same command resumes a study.\n"
        )
        sys.exit(130 if ctrl_c else StopRequested.EXIT_STATUS)
