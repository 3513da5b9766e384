"""A run that would repeat a FINISHED run copies its record instead of training again.

Tables of the thesis share rows: Table 4.5's "with augmentation" row, Table 4.7's "Fixed"
row and Table 4.10's "FlowNetS" row can be the same configuration, so a table sweep (and
the full reproduction, 3 seeds x 15 rows) would train the same network several times.
With ``trainer.reuse: true`` a run first computes its :func:`config_key`: a hash of its
resolved config without what cannot change its result (its ``tags``, the logger, the
progress bar, ``trainer.reuse`` itself), the dataset's fingerprint, the code (commit and
any uncommitted diff of ``src/`` and ``conf/``), torch's version and the CPU model. When a
FINISHED run of the store has the same key (tag ``config_key``) and its folder still holds
its ``model.pt``, the new run is recorded as a copy: its own name and tags (table, row),
the same params, every metric's history, the artifacts (all but Lightning's checkpoints)
and the folder's files, with the tag ``reused_from`` naming the original. Studies never
reuse (a trial's pruning reports would be missing).
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from swifttrack.training.mlflow_store import quiet_downloads

log = logging.getLogger(__name__)

#: Config entries that cannot change a run's result (removed before hashing).
IGNORED = ("tags", "logger", "trainer.progress", "trainer.reuse")
#: Files of a run's folder a copy gets (Lightning's checkpoints stay with the original).
FOLDER_FILES = ("model.pt", "metrics.json", "propagation")


def _code_state(root: Path) -> str:
    """The commit and a hash of any uncommitted change to ``src/`` and ``conf/``; "" when
    ``root`` is not a git checkout (then nothing is reused: the code is unknown)."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()  # fmt: skip
        diff = subprocess.run(["git", "diff", "HEAD", "--", "src", "conf"], cwd=root,
                              capture_output=True, timeout=10, check=True).stdout  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return ""
    return f"{head}+{hashlib.sha256(diff).hexdigest()[:12]}" if diff else head


def config_key(cfg: DictConfig, fingerprint: str, root: Path) -> str:
    """The hash two runs share exactly when they would train the same network on the same
    data with the same code, torch and CPU ("" when the code is unknown)."""
    import torch

    from swifttrack.inference.cpu import cpu_info

    code = _code_state(root)
    if not code:
        return ""
    conf = OmegaConf.to_container(cfg, resolve=True)
    for dotted in IGNORED:
        *parents, last = dotted.split(".")
        node = conf
        for p in parents:
            node = node.get(p, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(last, None)
    payload = json.dumps(
        [conf, fingerprint, code, torch.__version__, cpu_info().model], sort_keys=True,
        default=str,
    )  # fmt: skip
    return hashlib.sha256(payload.encode()).hexdigest()[:20]


def find_identical(tracking_uri: str, experiment: str, key: str) -> Any | None:
    """The newest FINISHED run of ``experiment`` tagged ``config_key=key`` whose folder
    still holds its ``model.pt``, or None."""
    from mlflow.tracking import MlflowClient

    if not key:
        return None
    client = MlflowClient(tracking_uri=tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return None
    found = client.search_runs(
        [exp.experiment_id],
        f"tags.config_key = '{key}' and attributes.status = 'FINISHED'",
        order_by=["attributes.start_time DESC"],
        max_results=20,
    )
    for run in found:
        if "reused_from" in run.data.tags:  # copy from the original, not from a copy
            continue
        if (Path(run.data.tags.get("output_dir", "")) / "model.pt").is_file():
            return run
    return None


def copy_record(original: Any, run: Any, out_dir: Path, start_tags: dict[str, str]) -> dict:
    """Copy ``original``'s metric histories, later tags, artifacts and folder files into
    the started run ``run`` (a ``RunLogger``) and ``out_dir``; returns its final metrics
    (its ``metrics.json``, else its latest metric values)."""
    from mlflow.entities import Metric

    client, src = run.client, original.info.run_id
    logged = set(client.get_run(run.run_id).data.metrics)  # the model's size: logged already
    items = []
    for key in set(original.data.metrics) - logged:
        for m in client.get_metric_history(src, key):
            items.append(Metric(m.key, m.value, m.timestamp, m.step))
    for i in range(0, len(items), 500):
        run._retry(client.log_batch, run.run_id, metrics=items[i : i + 500])
    later = {
        k: v for k, v in original.data.tags.items()
        if k not in start_tags and not k.startswith("mlflow.")
    }  # fmt: skip
    run.set_tags({**later, "reused_from": src})

    with quiet_downloads():
        _copy_artifacts(client, src, run)
    src_dir = Path(original.data.tags["output_dir"])
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in FOLDER_FILES if src_dir.resolve() != out_dir.resolve() else ():
        p = src_dir / name
        if p.is_dir():
            shutil.copytree(p, out_dir / name, dirs_exist_ok=True)
        elif p.is_file():
            shutil.copy2(p, out_dir / name)
    try:
        return json.loads((out_dir / "metrics.json").read_text())
    except (OSError, ValueError):
        return dict(original.data.metrics)


def _copy_artifacts(client: Any, src: str, run: Any) -> None:
    """``src``'s artifacts into ``run``, but Lightning's checkpoints (they stay with the
    original) and the config (the new run logged its own)."""
    with tempfile.TemporaryDirectory() as tmp:
        for art in client.list_artifacts(src):
            if art.path in ("checkpoints", "config_resolved.yaml"):
                continue
            run.log_artifact(Path(client.download_artifacts(src, art.path, tmp)))
