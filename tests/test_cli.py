"""An impossible config value ends src/train.py and src/track.py with one line naming the
key (exit 1), before a run or a multirun's first job starts; HYDRA_FULL_ERROR=1 keeps the
traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from _helpers import ROOT, isolated_env, run_python

THETA = "Error: config key 'loss.theta' must be a number in [0, 1], got "


def _run(tmp_path: Path, script: str, *args: str, full_error: bool = False):
    env = isolated_env(tmp_path)
    env.pop("HYDRA_FULL_ERROR", None)
    if full_error:
        env["HYDRA_FULL_ERROR"] = "1"
    return run_python(ROOT / "src" / script, *args, cwd=tmp_path, env=env, timeout=120)


def _lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


@pytest.mark.parametrize(
    "args, bad",
    [
        (["debug=smoke", "loss.theta=2"], "2"),
        (["-m", "debug=smoke", "loss.theta=2", "seed=0,1"], "2 (job debug=smoke loss.theta=2"),
        (["-m", "debug=smoke", "loss.theta=0.5,3", "seed=0"], "3 (job debug=smoke loss.theta=3"),
    ],
    ids=["run", "multirun", "swept value"],
)
@pytest.mark.slow
def test_train_impossible_value_is_one_line_before_any_job(tmp_path, args, bad):
    proc = _run(tmp_path, "train.py", *args)
    assert proc.returncode == 1
    lines = _lines(proc.stderr)
    assert len(lines) == 1 and lines[0].startswith(THETA + bad), proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert not (tmp_path / "outputs").exists()  # no run folder, no multirun, no dataset


@pytest.mark.slow
def test_full_hydra_error_keeps_the_traceback(tmp_path):
    proc = _run(tmp_path, "train.py", "debug=smoke", "loss.theta=2", full_error=True)
    assert proc.returncode == 1
    assert "Traceback" in proc.stderr
    assert _lines(proc.stderr)[-1].startswith("ValueError: config key 'loss.theta'")


@pytest.mark.slow
def test_a_data_error_is_one_line_naming_the_file_and_the_trace_under_full_error(
    tiny_dataset, tmp_path
):
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset, root)
    camera = sorted((root / "train").glob("*/scene_camera.json"))[0]
    camera.write_text('{"0": {"cam_K": "wide"}}')
    args = ["debug=smoke", f"data.root={root}", "evaluation.propagation=false"]
    proc = _run(tmp_path, "train.py", *args)
    assert proc.returncode == 1
    errors = [line for line in _lines(proc.stderr) if line.startswith("Error: ")]
    assert len(errors) == 1, proc.stderr[-3000:]
    assert str(camera.parent) in errors[0] and "scene_camera.json" in errors[0], errors
    assert "Traceback" not in proc.stdout + proc.stderr
    full = _run(tmp_path, "train.py", *args, full_error=True)
    assert full.returncode == 1 and "Traceback" in full.stderr


def test_track_bad_checkpoint_is_one_line(tmp_path):
    proc = _run(tmp_path, "track.py", f"checkpoint={tmp_path / 'none.pt'}")
    assert proc.returncode == 1
    assert _lines(proc.stderr) == [f"Error: {tmp_path / 'none.pt'}: checkpoint not found "
                                   "(expected model.pt or a run id)."]  # fmt: skip


def test_reproduce_minutes_budget_names_the_steps_flag(tmp_path):
    """A budget in minutes would make the tables depend on the machine's load."""
    proc = _run(tmp_path, "reproduce.py", "--minutes-per-run", "0.75")
    assert proc.returncode == 2
    assert "--steps-per-run" in _lines(proc.stderr)[-1], proc.stderr
    assert not (tmp_path / "outputs").exists()  # nothing ran


def test_reproduce_plan_gives_each_stage_its_expected_time_and_learns_the_measured_one(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("reproduce", ROOT / "src" / "reproduce.py")
    rep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rep)
    names = ["table_4_3", "report"]
    first = rep.Plan(names, tmp_path, first_run=True)
    want = rep.STAGE_MIN["table_4_3"] + rep.FIRST_RUN_MIN["table_4_3"]
    assert first.expected == {"table_4_3": want, "report": rep.STAGE_MIN["report"]}
    assert "2 stages, expected about" in first.summary()
    line = first.start("table_4_3")
    assert line.startswith(f"stage 1/2, expected {want:.1f} min; ") and "ETA " in line
    first.done("table_4_3", 1.25)
    later = rep.Plan(names, tmp_path, first_run=False)  # the last measured time
    assert later.expected["table_4_3"] == 1.25


def test_the_full_reproduction_resumes_with_the_seeds_not_yet_finished(tmp_path, monkeypatch):
    """A seed that FINISHED at this budget on this dataset is not run again; one that
    failed, ran another budget or another dataset, or that the time cap stopped, is."""
    import importlib.util

    from hydra import compose, initialize_config_dir
    from mlflow.tracking import MlflowClient

    from swifttrack.data.root import planned_root

    monkeypatch.setenv("SWIFTTRACK_DATA", str(tmp_path / "data"))
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # the store under tmp_path
    spec = importlib.util.spec_from_file_location("reproduce", ROOT / "src" / "reproduce.py")
    rep = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rep)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        folder = planned_root(compose("train")).name
    assert folder.startswith("synthetic_") and not (tmp_path / "data").exists()  # not made
    client = MlflowClient(tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}")
    exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / "art"))
    for row, seed, status, steps, data, ended in (
        ("aug_no", 0, "FINISHED", "300", folder, "steps"),
        ("aug_no", 1, "FAILED", "300", folder, "steps"),
        ("aug_no", 2, "FINISHED", "200", folder, "steps"),
        ("aug_no", 1, "FINISHED", "300", "other", "steps"),
        ("aug_yes", 0, "FINISHED", "300", folder, "time"),  # the safety cap stopped it
    ):
        tags = {"table": "4.5", "row": row, "seed": str(seed), "budget_steps": steps,
                "dataset_root": f"/x/{data}", "budget_exhausted": ended}  # fmt: skip
        client.set_terminated(client.create_run(exp, tags=tags).info.run_id, status)
    args = rep._parse(["--full", "--steps-per-run", "300", "--tables", "table_4_5", "--skip-bench",
                       "--study-trials", "0", "trainer.max_time_min=null"])  # fmt: skip
    stages = dict(rep._stages(args, tmp_path))
    assert list(stages) == ["table_4_5 row aug_no, seeds 1,2", "table_4_5 row aug_yes, seeds 0,1,2",
                            "report"]  # fmt: skip
    cmd = stages["table_4_5 row aug_no, seeds 1,2"]
    assert "+sweeps/rows=aug_no" in cmd and "seed=1,2" in cmd and "trainer.max_steps=300" in cmd
    assert "trainer.max_time_min=null" in cmd  # the overrides reach every run
    assert rep.STAGE_MIN["table_4_5 row aug_no, seeds 1,2"] == pytest.approx(
        2 * (rep.FULL_RUN_MIN + 300 * rep.FULL_STEP_S / 60)
    )
    assert stages["report"][-2:] == ["--seeds", "3"]
    # Seeds finished elsewhere, shipped as a bundle (a reproduction in parts), count as done.
    part = tmp_path / "part"
    part.mkdir()
    (part / "runs.csv").write_text(
        "run_id,status,tags.table,tags.row,tags.seed,tags.budget_steps,tags.dataset_root,"
        "tags.budget_exhausted\n"
        f"a,FINISHED,4.5,aug_yes,0,300,{folder},steps\nb,FINISHED,4.5,aug_yes,1,200,{folder},\n"
        f"c,FAILED,4.5,aug_yes,2,300,{folder},\nd,FINISHED,4.5,aug_no,1,300,{folder},steps\n"
        f"e,FINISHED,4.5,aug_no,2,300,{folder},time\n"
    )
    parted = rep._parse(["--full", "--steps-per-run", "300", "--tables", "table_4_5",
                         "--skip-bench", "--study-trials", "0", "--parts", str(part)])  # fmt: skip
    assert list(dict(rep._stages(parted, tmp_path))) == [
        "table_4_5 row aug_no, seeds 2", "table_4_5 row aug_yes, seeds 1,2", "report"
    ]  # fmt: skip
    with pytest.raises(SystemExit):
        rep._parse(["--full", "--parts", str(tmp_path / "nowhere")])
    with pytest.raises(SystemExit):
        rep._parse(["--full", "trainer.max_time_min"])  # not KEY=VALUE
    # An override that names another dataset folder: none of its seeds is done.
    smooth = rep._parse(["--full", "--steps-per-run", "300", "--tables", "table_4_5",
                         "--skip-bench", "--study-trials", "0", "data.preset=smooth"])  # fmt: skip
    assert list(dict(rep._stages(smooth, tmp_path))) == [
        "table_4_5 row aug_no, seeds 0,1,2", "table_4_5 row aug_yes, seeds 0,1,2", "report"
    ]  # fmt: skip
    # The runs write to MLFLOW_TRACKING_URI where it is set: the resume reads the same store.
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    assert list(dict(rep._stages(args, tmp_path / "elsewhere"))) == list(stages)


def test_train_help_lists_each_group_once_without_walking_the_checkout(tmp_path):
    """The sweeps group's search path is a folder holding only ``sweeps``, so ``--help``
    neither walks ``.venv``, ``data`` and ``outputs`` (it hung on a used checkout) nor lists
    ``conf/<group>`` beside ``<group>``."""
    proc = run_python(ROOT / "src" / "train.py", "--help", timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    groups = proc.stdout.split("== Configuration groups ==")[1].split("== Config ==")[0]
    names = [line.split(":")[0] for line in groups.splitlines() if ":" in line]
    assert "backbone" in names and "sweeps" in names and "sweeps/rows" in names
    assert len(names) == len(set(names)) and not [n for n in names if n.startswith("conf")]
