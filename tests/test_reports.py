"""Thesis table sweeps and the report: sweep files compose with the real config, the
aggregation over seeds on fake MLflow runs, and (slow) a smoke table sweep end to end."""

from __future__ import annotations

import itertools
import math
import sys

import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf

from _helpers import ROOT, TRAIN, isolated_env, run_python
from _helpers import compose_train as _compose
from swifttrack.config import validate

sys.path.insert(0, str(ROOT / "reports"))

import _tables  # noqa: E402
import _writers  # noqa: E402
import make_tables  # noqa: E402
import thesis_values as TV  # noqa: E402

#: Settings every row of a table shares (thesis chapter 4), and what the rows vary.
SHARED = {
    "table_4_3": {
        "backbone.name": "flownets",
        "balancer.name": "fixed",
        "augmentation.name": "none",
    },
    "table_4_5": {
        "backbone.name": "flownets",
        "loss.name": "essential",
        "loss.theta": 0.5,
        "balancer.name": "fixed",
    },
    "table_4_7": {
        "backbone.name": "flownets",
        "loss.name": "essential",
        "loss.theta": 0.5,
        "augmentation.name": "jitter",
    },
    "table_4_10": {
        "loss.name": "essential",
        "loss.theta": 0.5,
        "balancer.name": "rlw",
        "augmentation.name": "jitter",
    },
}
ROW_SETTINGS = {
    "mul_1_1_1_1": {"loss.name": "multifaceted", "loss.beta": 1.0, "loss.gamma": 1.0},
    "mul_1_4.75_1495_1200": {
        "loss.name": "multifaceted",
        "loss.beta": 4.75,
        "loss.gamma": 1495.0,
        "loss.delta": 1200.0,
    },
    "mul_1_1.6_900_460": {
        "loss.name": "multifaceted",
        "loss.beta": 1.6,
        "loss.gamma": 900.0,
        "loss.delta": 460.0,
    },
    "ess_0.5": {"loss.name": "essential", "loss.theta": 0.5},
    "ess_0.17": {"loss.name": "essential", "loss.theta": 0.17},
    "ess_0.3": {"loss.name": "essential", "loss.theta": 0.3},
    "aug_no": {"augmentation.name": "none"},
    "aug_yes": {"augmentation.name": "jitter"},
    "bal_fixed": {"balancer.name": "fixed"},
    "bal_rlw": {"balancer.name": "rlw"},
    "bal_uncertainty": {"balancer.name": "uncertainty"},
    "bal_cagrad": {"balancer.name": "cagrad"},
    "bb_vgg16": {"backbone.name": "vgg16"},
    "bb_flownets": {"backbone.name": "flownets"},
    "bb_lightflow": {"backbone.name": "lightflow"},
}


@pytest.mark.parametrize("sweep", sorted(SHARED))
def test_sweep_file_rows_compose_with_the_real_config(sweep, tiny_dataset):
    table = sweep.removeprefix("table_").replace("_", ".")
    cfg = _compose(f"sweeps={sweep}", hydra=True)
    assert cfg.hydra.sweeper._target_.endswith("BasicSweeper")
    params = cfg.hydra.sweeper.params
    rows = str(params["+sweeps/rows"]).split(",")
    seeds = str(params["seed"]).split(",")
    assert seeds == ["0", "1", "2"]
    # The rows, in the thesis's order, are the report's rows and the thesis module's keys.
    spec = _tables.SPECS[table]
    assert rows == [r for r, _ in spec.rows]
    assert set(rows) == set(TV.TABLES[table])
    for row, seed in itertools.product(rows, seeds[:1]):
        job = _compose(
            f"sweeps={sweep}",
            f"+sweeps/rows={row}",
            f"seed={seed}",
            "debug=smoke",
            f"data.root={tiny_dataset}",
        )
        assert dict(job.tags) == {"table": table, "row": row}
        assert job.seed == int(seed) and job.input_size == 64
        for key, want in {**SHARED[sweep], **ROW_SETTINGS[row]}.items():
            assert OmegaConf.select(job, key) == want, (sweep, row, key)
        validate(job)


# --------------------------------------------------------------------------------------
# Aggregation on fake runs (no training)
# --------------------------------------------------------------------------------------


def _log_fake(client, exp_id, row, seed, status, metrics, table="4.5", tags=None):
    tags = {"table": table, "row": row, "seed": str(seed), **(tags or {})}
    run = client.create_run(exp_id, tags=tags)
    for k, v in metrics.items():
        client.log_metric(run.info.run_id, k, v)
    client.set_terminated(run.info.run_id, status)
    return run.info.run_id


def test_aggregation_excludes_failed_runs_and_flags_missing_seeds(tmp_path):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / "art"))
    vals = {0: 90.0, 1: 92.0, 2: 97.0}
    for seed, v in vals.items():
        _log_fake(client, exp, "aug_no", seed, "FINISHED", {"ssf/iou": v, "ssf/add": v / 10})
    _log_fake(client, exp, "aug_no", 1, "FAILED", {"ssf/iou": 0.0})  # a failed retry of seed 1
    # A later run of seed 0 that the safety cap stopped: the latest, but not its budget's.
    capped = {"budget_exhausted": "time"}
    _log_fake(client, exp, "aug_no", 0, "FINISHED", {"ssf/iou": 10.0}, tags=capped)
    _log_fake(client, exp, "aug_yes", 0, "FINISHED", {"ssf/iou": 80.0})
    _log_fake(client, exp, "aug_yes", 1, "FINISHED", {"ssf/iou": 81.0})
    _log_fake(client, exp, "aug_yes", 2, "FAILED", {"ssf/iou": 1.0})
    _log_fake(client, exp, "bal_rlw", 0, "FINISHED", {"ssf/iou": 1.0}, table="4.7")
    untagged = client.create_run(exp)  # not a table run: ignored
    client.set_terminated(untagged.info.run_id, "FINISHED")

    runs = _tables.load_runs(uri, "swifttrack")
    assert len(runs) == 9
    ours, ident = _tables.aggregate(runs, _tables.SPECS["4.5"], n_seeds=3)
    no, yes = ours
    assert (no.n, no.n_failed, no.n_capped, no.missing) == (3, 1, 1, None)
    assert no.mean["ssf/iou"] == pytest.approx(np.mean(list(vals.values())))
    assert no.sd["ssf/iou"] == pytest.approx(np.std(list(vals.values()), ddof=1))
    assert "1 failed" in no.note and "1 time-capped run(s) excluded" in no.note
    import bundle

    assert "time" not in set(bundle.table_runs(uri).get("tags.budget_exhausted", []))
    assert len(bundle.table_runs(uri)) == 6  # the FINISHED table runs but the capped one
    assert yes.missing == "2 of 3 seeds finished, 1 run(s) failed"
    assert yes.mean == {} and yes.n == 0
    # Identity metrics were not logged by these fake runs: "not logged", never filled in.
    assert math.isnan(ident[0].mean["ssf/iou"])

    out = tmp_path / "report"
    make_tables.main(
        [
            "--out",
            str(out),
            "--tracking-uri",
            uri,
            "--seeds",
            "3",
            "--bench-csv",
            str(tmp_path / "none.csv"),
        ]
    )
    df = pd.read_csv(out / "table_4_5.csv")
    mine = df[df.source == "ours"].set_index("row")
    assert mine.loc["aug_no", "status"] == "ok" and mine.loc["aug_no", "n_failed"] == 1
    assert mine.loc["aug_no", "ssf/iou_mean"] == pytest.approx(93.0)
    assert mine.loc["aug_yes", "status"] == "missing" and math.isnan(
        mine.loc["aug_yes", "ssf/iou_mean"]
    )
    assert "2 of 3 seeds finished" in mine.loc["aug_yes", "note"]
    md = (out / "table_4_5.md").read_text()
    assert "missing: 2 of 3 seeds finished" in md and "93.00 ± 3.61" in md
    assert "94.91" in md and "thesis" in md  # the thesis's value beside ours
    assert "not measured" in (out / "table_4_12.md").read_text()
    assert "missing: no runs" in (out / "table_4_3.md").read_text()
    assert "38.7 M" in (out / "REPORT.md").read_text()  # Table 4.9's whole-FlowNetS note
    # The headers say n, and ± only from n = 2: aug_no has 3 seeds.
    assert "ours (mean ± sd, n=3); 1 failed run(s) excluded" in md


def test_one_seed_tables_borrow_the_repeated_rows_seed_sd_and_state_the_lead_over_identity(
    tmp_path,
):
    """A store with one row of Table 4.3 repeated (seeds 0-2): Table 4.5, one seed a row,
    compares its row range with that seed sd and says each row's smallest lead over identity."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / "art"))
    ident = {"s10f/identity_iou": 89.0}
    for seed, v in enumerate([95.0, 95.5, 96.0]):  # sd 0.5
        _log_fake(client, exp, "ess_0.17", seed, "FINISHED", {"s10f/iou": v, **ident}, "4.3")
    _log_fake(client, exp, "ess_0.5", 0, "FINISHED", {"s10f/iou": 94.0, **ident}, "4.3")
    _log_fake(client, exp, "aug_no", 0, "FINISHED", {"s10f/iou": 92.0, **ident})
    _log_fake(client, exp, "aug_yes", 0, "FINISHED", {"s10f/iou": 94.0, **ident})
    out = tmp_path / "report"
    make_tables.main(["--out", str(out), "--tracking-uri", uri, "--seeds", "1",
                      "--bench-csv", str(tmp_path / "none.csv"), "--bundle", "none"])  # fmt: skip
    text = (out / "REPORT.md").read_text()
    t45 = text[text.index("Table 4.5:") : text.index("Table 4.6, our")]
    assert "s10f/iou: range 2.00 vs sd 0.50" in t45
    assert "the seed sd is that of the repeated row of Table 4.3" in t45
    assert "s10f/iou +3.00 (6.0 sd)" in t45  # aug_no: 92 - 89
    t43 = text[text.index("Table 4.3:") : text.index("Table 4.4, our")]
    assert "repeated row" not in t43 and "s10f/iou +5.00 (10.0 sd)" in t43


def test_video_tables_say_which_propagation_strategy_ran(tmp_path):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / "art"))
    video = {"video1/iou": 80.0, "video1/add": 9.0, "ssf/iou": 70.0, "ssf/add": 5.0}
    anchored = {"propagation": "anchored"}
    _log_fake(client, exp, "aug_no", 0, "FINISHED", video, tags=anchored)
    _log_fake(client, exp, "aug_yes", 0, "FINISHED", video, tags=anchored)
    runs = _tables.load_runs(uri, "swifttrack")
    spec = _tables.SPECS["4.6"]
    ours, _ = _tables.aggregate(runs, spec, n_seeds=1)
    assert [r.propagation for r in ours] == [["anchored"], ["anchored"]]
    assert _tables.propagation_text(spec, ours) == "propagation: anchored"
    # A run from before the tag ran the only strategy then: chained.
    _log_fake(client, exp, "aug_yes", 1, "FINISHED", video)
    ours, _ = _tables.aggregate(_tables.load_runs(uri, "swifttrack"), spec, n_seeds=1)
    assert _tables.propagation_text(spec, ours) == (
        "propagation: mixed, No: anchored, Yes: anchored+chained"
    )
    out = tmp_path / "report"
    make_tables.main(
        ["--out", str(out), "--tracking-uri", uri, "--seeds", "1",
         "--bench-csv", str(tmp_path / "none.csv"), "--bundle", "none"]
    )  # fmt: skip
    md = (out / "table_4_6.md").read_text().splitlines()[0]
    assert "propagation: mixed, No: anchored, Yes: anchored+chained; budget" in md, md
    assert "propagation" not in (out / "table_4_5.md").read_text().splitlines()[0]  # pairs
    assert "propagation: mixed" in (out / "table_4_6.tex").read_text().splitlines()[0]
    df = pd.read_csv(out / "table_4_6.csv").set_index(["row", "source"])
    assert df.loc[("aug_yes", "ours"), "propagation"] == "anchored+chained"
    assert df.loc[("aug_no", "thesis"), "propagation"] == "chained"
    assert "propagation" not in pd.read_csv(out / "table_4_5.csv")


def test_a_smoke_run_or_another_dataset_never_changes_a_tables_rows(tmp_path):
    """Tables compare like with like: the regime (budget, dataset) with the most finished
    runs is shown, others are left out and counted in the caption."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / "art"))
    full = {"budget_steps": "200", "dataset_root": "/d/synthetic_handheld_c08b9a2cb0",
            "dataset_fingerprint": "ab12"}  # fmt: skip
    for row in ("aug_no", "aug_yes"):
        for seed, v in enumerate([90.0, 91.0, 92.0]):
            _log_fake(client, exp, row, seed, "FINISHED", {"ssf/iou": v}, tags=full)
    spec = _tables.SPECS["4.5"]
    before, _ = _tables.aggregate(_tables.load_runs(uri, "swifttrack"), spec, n_seeds=3)
    smoke = {**full, "budget_steps": "6"}
    other = {**full, "dataset_root": "/d/synthetic_smooth_dfa7e88d6e", "dataset_fingerprint": "cd"}
    for tags in (smoke, other):  # later, and with other values
        _log_fake(client, exp, "aug_no", 0, "FINISHED", {"ssf/iou": 10.0}, tags=tags)
        _log_fake(client, exp, "aug_yes", 0, "FINISHED", {"ssf/iou": 11.0}, tags=tags)
    after, _ = _tables.aggregate(_tables.load_runs(uri, "swifttrack"), spec, n_seeds=3)
    for b, a in zip(before, after, strict=True):
        assert (a.mean, a.sd, a.n, a.run_ids) == (b.mean, b.sd, b.n, b.run_ids)
    assert after[0].regime == "200 steps, synthetic_handheld_c08b9a2cb0 (ab12)"
    assert _tables.regime_text(after) == (
        "budget and dataset: 200 steps, synthetic_handheld_c08b9a2cb0 (ab12); 4 run(s) of "
        "other budgets or datasets left out"
    )
    out = tmp_path / "report"
    make_tables.main(["--out", str(out), "--tracking-uri", uri, "--seeds", "3",
                      "--bench-csv", str(tmp_path / "none.csv"), "--bundle", "none"])  # fmt: skip
    caption = (out / "table_4_5.md").read_text().splitlines()[0]
    assert "200 steps, synthetic_handheld_c08b9a2cb0" in caption and "4 run(s)" in caption


def test_source_label_says_n_and_shows_sd_only_from_two_seeds():
    one = _tables.RowResult("aug_no", "No", n=1, mean={"ssf/iou": 90.0}, sd={"ssf/iou": math.nan})
    three = _tables.RowResult("aug_no", "No", n=3, mean={"ssf/iou": 90.0}, sd={"ssf/iou": 1.5})
    gone = _tables.RowResult("aug_no", "No", missing="no runs")
    assert _writers.source_label("ours", one) == "ours (n=1)"
    assert _writers.cell(one, "ssf/iou") == "90.00"
    assert _writers.source_label("ours", three) == "ours (mean ± sd, n=3)"
    assert _writers.cell(three, "ssf/iou") == "90.00 ± 1.50"
    assert _writers.source_label("ours", gone) == "ours (missing: no runs)"


def test_report_html_is_rendered_markdown(tmp_path):
    rep = make_tables.Report(tmp_path)
    rep.heading("Dataset", 2)
    rep.para("Computed from `data/x`. *Found*: inside the crop.")
    rep.table(["row", "a|b"], [["L_ess, θ=0.17", "93.00 ± 3.61"]])
    (tmp_path / "figures").mkdir()
    rep.image(tmp_path / "figures" / "f.png", "Fig. 4.9: video 1")
    rep.write()
    page = (tmp_path / "REPORT.html").read_text()
    assert "<h2>Dataset</h2>" in page
    assert "<code>data/x</code>" in page and "<em>Found</em>" in page
    assert "`" not in page and "*Found*" not in page  # no raw Markdown left
    assert "<th>a|b</th>" in page and "<td>93.00 ± 3.61</td>" in page
    assert '<img alt="Fig. 4.9: video 1" src="figures/f.png"' in page
    assert "<style>" in page and "border" in page  # bordered tables


def test_speed_table_reports_sd_in_seconds_beside_the_thesis_variance(tmp_path):
    rows = [
        {"kind": "model", "device": "cpu", "backbone": b, "input_size": 64, "preset": "full",
         "mode": "eager", "mean_s": 0.01, "sd_s": 0.002, "fps": 100.0}
        for b in ("vgg16", "flownets", "lightflow")
    ]  # fmt: skip
    bench = tmp_path / "bench.csv"
    pd.DataFrame(rows).to_csv(bench, index=False)
    rep = make_tables.Report(tmp_path)
    make_tables.speed_tables(rep, tmp_path, bench)
    md = (tmp_path / "table_4_12.md").read_text()
    assert "Variance (s) " not in md.replace("'Inference Variance (s)'", "")
    assert "| Inference sd (s), ours cpu full eager | 0.00200 | 0.00200 | 0.00200 |" in md
    # The thesis's printed "variance" (s²) and its square root, the sd comparable with ours.
    sd_fl = math.sqrt(TV.TABLE_4_12["flownets"]["var_s2"])
    assert f"| {sd_fl:.5f} |" in md and "Inference variance (s²), thesis (GPU) as printed" in md
    # A CSV from before sd_s holds var_s, a variance in s²: its square root is the sd.
    old = pd.DataFrame(rows).drop(columns="sd_s").assign(var_s=4e-6)
    old.to_csv(bench, index=False)
    make_tables.speed_tables(rep, tmp_path, bench)
    assert (
        "| Inference sd (s), ours cpu full eager | 0.00200 |"
        in (tmp_path / "table_4_12.md").read_text()
    )


def test_report_draws_the_error_curve_where_a_run_logged_it(tmp_path):
    from mlflow.tracking import MlflowClient

    from swifttrack.tracking.curve import write_error_curve

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / "art"))

    def log_curve(row: str, table: str, hold_mm_per_frame: float) -> str:
        rows = [
            {"tracker": t, "frame": f, "source": "estimator" if f % 5 == 0 else "tracker",
             "lost": 0, "iou": 100.0 - (f % 5) * (1 if t == "swifttrack" else 4),
             "add": float(f % 5) * (1 if t == "swifttrack" else hold_mm_per_frame), "adds": 0.0}
            for t in ("swifttrack", "estimator") for f in range(10)
        ]  # fmt: skip
        _, csv_path, _ = write_error_curve(rows, 5, tmp_path / row, "t")
        run_id = _log_fake(client, exp, row, 0, "FINISHED", {}, table=table)
        client.log_artifact(run_id, str(csv_path), "propagation")
        return run_id

    with_curve = log_curve("bb_lightflow", "4.10", 3.0)
    without = _log_fake(client, exp, "ess_0.5", 0, "FINISHED", {}, table="4.3")
    fixed = log_curve("bal_fixed", "4.7", 3.0)
    log_curve("bal_rlw", "4.7", 6.0)  # other videos: its hold differs
    runs = _tables.load_runs(uri, "swifttrack")
    out = tmp_path / "report"
    (out / "figures").mkdir(parents=True)
    rep = make_tables.Report(out)
    make_tables.curve_figures(rep, out, client, runs)
    rep.write()
    md = (out / "REPORT.md").read_text()
    assert "![Error vs frames since the update, table 4.11 (Backbones)" in md
    assert (out / "figures" / "curve_table_4_11.png").is_file()
    # Mean ADD over frames 1-4: SwiftTrack (1 + 2 + 3 + 4) / 4, hold 3 times that.
    assert f"Light Flow ({with_curve[:8]}, seed 0): 2.50 mm; hold 7.50 mm" in md
    caption = next(c for c in md.splitlines() if c.startswith("*Error vs frames") and "4.11" in c)
    assert "No finished run: VGG16, FlowNet Simple." in caption and "differ" not in caption
    data = pd.read_csv(out / "curve_table_4_11.csv")
    assert data[data.row == "hold"]["add"].tolist() == [0.0, 3.0, 6.0, 9.0, 12.0]
    # A table whose run logged no curve, and tables without runs, say so.
    assert (
        f"table 4.4 (Multifaceted vs Essential loss): missing, runs without "
        f"error_vs_frames.csv: L_ess, θ=0.5 (run {without[:8]})." in md
    )
    no_runs = "table 4.6 (Training with / without data augmentation): missing, no finished run"
    assert f"{no_runs} of table 4.5." in md
    assert (
        f"The runs' holds differ (other videos or frames): No Balance ({fixed[:8]}, seed 0)'s" in md
    )
    assert '<img alt="Error vs frames' in (out / "REPORT.html").read_text()


def test_crop_outcomes_found_partial_missed():
    from swifttrack.data.synthetic import crop_outcomes

    prev = np.array([[100, 100, 20, 20]] * 3, dtype=float)  # crop at 10 %: 99..121
    now = np.array([[100, 100, 20, 20], [110, 100, 20, 20], [130, 100, 20, 20]], dtype=float)
    assert crop_outcomes(prev, now, 0.1).tolist() == [0, 1, 2]


def test_markdown_table_escapes_pipes():
    md = _writers.markdown_table(["a", "b"], [["x|y", "1"]])
    assert md.splitlines() == ["| a | b |", "|---|---|", "| x\\|y | 1 |"]


# --------------------------------------------------------------------------------------
# Smoke table sweep end to end
# --------------------------------------------------------------------------------------


@pytest.mark.slow
def test_smoke_table_sweep_then_report(tiny_dataset, tmp_path):
    from mlflow.tracking import MlflowClient

    env = isolated_env(tmp_path)
    proc = run_python(
        TRAIN,
        "-m",
        "sweeps=table_4_5",
        "debug=smoke",
        f"data.root={tiny_dataset}",
        "evaluation.propagation=true",
        "seed=0",
        "trainer.num_threads=1",
        cwd=tmp_path,
        env=env,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]

    uri = f"sqlite:///{tmp_path / 'outputs' / 'mlflow.db'}"
    out = tmp_path / "report"
    args = ["--out", str(out), "--tracking-uri", uri, "--seeds", "1"]
    rc = run_python(ROOT / "reports" / "make_tables.py", *args, cwd=tmp_path, env=env, timeout=300)
    assert rc.returncode == 0, rc.stderr[-3000:]

    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("swifttrack")
    runs = client.search_runs([exp.experiment_id], "tags.table = '4.5'")
    assert sorted(r.data.tags["row"] for r in runs) == ["aug_no", "aug_yes"]
    assert {r.data.tags["propagation"] for r in runs} == {"chained"}  # the default's
    assert {r.data.params["evaluation.tracker.propagation"] for r in runs} == {"chained"}
    assert "propagation: chained;" in (out / "table_4_6.md").read_text().splitlines()[0]
    for table in ("4.5", "4.6"):
        spec = _tables.SPECS[table]
        df = pd.read_csv(out / f"table_{table.replace('.', '_')}.csv")
        for row, _ in spec.rows:
            mine = [r for r in runs if r.data.tags["row"] == row and r.info.status == "FINISHED"]
            ours = df[(df.row == row) & (df.source == "ours")].iloc[0]
            assert ours.n == len(mine) == 1 and ours.status == "ok"
            for col in spec.columns:
                if col not in mine[0].data.metrics:  # the tiny dataset has one test video
                    assert math.isnan(ours[f"{col}_mean"]), (row, col)
                    continue
                v = [r.data.metrics[col] for r in mine]
                assert ours[f"{col}_mean"] == pytest.approx(np.mean(v), rel=1e-9), (row, col)
            th = df[(df.row == row) & (df.source == "thesis")].iloc[0]
            for col in spec.columns:
                assert th[f"{col}_mean"] == TV.TABLES[table][row][col]
    t46 = pd.read_csv(out / "table_4_6.csv")
    assert np.isfinite(t46[t46.source == "ours"]["video1/iou_mean"]).all()
    # Rows without runs are shown as missing, with the reason.
    t43 = pd.read_csv(out / "table_4_3.csv")
    assert set(t43[t43.source == "ours"].status) == {"missing"}
    assert "missing: no runs" in (out / "table_4_3.md").read_text()
    report = (out / "REPORT.md").read_text()
    for name in ("fig_4_2_shift_gap1.png", "fig_4_10_aug_yes.png", "curve_table_4_6.png"):
        assert f"figures/{name}" in report and (out / "figures" / name).is_file()
    for ext in ("md", "csv", "tex"):
        for t in ("4_1", "4_2", "4_5", "4_6", "4_9", "4_12"):
            assert (out / f"table_{t}.{ext}").is_file()
    assert (out / "REPORT.html").is_file()


def test_shift_bins_resolve_sub_pixel_shifts_and_cover_all():
    import _figures

    small = np.linspace(0.05, 1.95, 200)  # 1-frame gap: about a pixel
    edges = _figures._shift_bins(small)
    assert np.allclose(np.diff(edges), 0.25) and edges[0] == 0.0 and edges[-1] >= small.max()
    large = np.linspace(0.5, 14.5, 200)
    edges = _figures._shift_bins(large)
    assert np.allclose(np.diff(edges), 1.0) and edges[-1] >= np.percentile(large, 99)


def _verdict_runs(values: dict[str, list[float]], table: str = "4.10") -> pd.DataFrame:
    rows = []
    for row, vals in values.items():
        for seed, v in enumerate(vals):
            rows.append({"run_id": f"{row}{seed}", "status": "FINISHED", "start_time": len(rows),
                         "tags.table": table, "tags.row": row, "tags.seed": str(seed),
                         "metrics.d10f/add": v})  # fmt: skip
    return pd.DataFrame(rows)


def test_verdicts_hold_reverse_or_say_how_many_seeds_would_resolve():
    import _verdicts

    # Table 4.10: the thesis's best D-10F ADD is FlowNet Simple's.
    holds = _verdict_runs({"bb_flownets": [5.0, 5.1, 5.2], "bb_vgg16": [6.0, 6.2, 6.1],
                           "bb_lightflow": [5.9, 6.0, 6.2]})  # fmt: skip
    v = _verdicts.table_verdict(holds, "4.10", 3)
    assert v.claim.startswith("FlowNet Simple best on D-10F ADD") and v.verdict == "holds"
    assert v.n == 3 and "[" in v.interval
    rev = _verdict_runs({"bb_flownets": [6.0, 6.1, 6.2], "bb_vgg16": [5.0, 5.2, 5.1],
                         "bb_lightflow": [6.5, 6.6, 6.7]})  # fmt: skip
    assert _verdicts.table_verdict(rev, "4.10", 3).verdict == "reversed (VGG16 better)"
    noisy = _verdict_runs({"bb_flownets": [5.0, 6.0, 5.5], "bb_vgg16": [5.6, 5.4, 5.9],
                           "bb_lightflow": [7.0, 7.1, 7.2]})  # fmt: skip
    v = _verdicts.table_verdict(noisy, "4.10", 3)
    assert v.verdict.startswith("not resolved at 3 seed(s) (vs VGG16: about ") and v.n == 3
    one = _verdict_runs({"bb_flownets": [5.0], "bb_vgg16": [6.0], "bb_lightflow": [7.0]})
    v = _verdicts.table_verdict(one, "4.10", 1)
    assert v.verdict == "not resolved at 1 seed(s) (vs VGG16: more than 1 seed)"
    assert v.interval == "VGG16 - FlowNet Simple: +1.00 mm"
    none = _verdicts.table_verdict(_verdict_runs({"bb_vgg16": [6.0]}), "4.10", 1)
    assert none.verdict == "no runs"


def test_a_one_seed_verdict_estimates_the_seeds_from_a_repeated_rows_sd():
    import _verdicts

    one = _verdict_runs({"bb_flownets": [5.0], "bb_vgg16": [6.0], "bb_lightflow": [7.0]})
    v = _verdicts.table_verdict(one, "4.10", 1, noise=0.5)
    # sd of a difference sqrt(2) x 0.5; (2 x 0.707 / 1.0)^2 = 2 -> at least n + 1 = 2
    assert v.verdict == (
        "not resolved at 1 seed(s) (vs VGG16: about 2 seeds at the repeated row's seed sd)"
    )
    rep = _verdict_runs({"ess_0.17": [5.0, 5.5, 6.0], "ess_0.5": [5.2]}, table="4.3")
    assert _verdicts.seed_sd(rep, _verdicts.PAIR_MEASURE, ["4.3"]) == pytest.approx(0.5)
    tiny = _verdict_runs({"bb_flownets": [5.0], "bb_vgg16": [5.001], "bb_lightflow": [7.0]})
    v = _verdicts.table_verdict(tiny, "4.10", 1, noise=0.5)
    assert "more than 100 seeds at the repeated row's seed sd: no difference" in v.verdict


def test_a_video_tables_caption_says_when_its_runs_followed_part_of_each_video():
    ours = [_tables.RowResult("aug_no", "No", propagation=["anchored/10"], video_frames=["300"])]
    text = _tables.propagation_text(_tables.SPECS["4.6"], ours)
    assert text == "propagation: anchored/10; the first 300 frames of each video"
    ours[0].video_frames = ["all"]
    assert _tables.propagation_text(_tables.SPECS["4.6"], ours) == "propagation: anchored/10"


def test_the_best_row_is_bold_and_rows_within_two_seed_sd_are_marked():
    import _writers

    spec = _tables.SPECS["4.5"]
    no = _tables.RowResult("aug_no", "No", n=1, mean={"ssf/iou": 90.0, "ssf/add": 5.0})
    yes = _tables.RowResult("aug_yes", "Yes", n=1, mean={"ssf/iou": 89.5, "ssf/add": 7.0})
    marks = _writers.noise_marks(spec, [no, yes], {"ssf/iou": 0.3, "ssf/add": 0.3})
    assert marks == {("aug_no", "ssf/iou"): "best", ("aug_yes", "ssf/iou"): "noise",
                     ("aug_no", "ssf/add"): "best"}  # fmt: skip
    _, body = _writers.table_body(spec, [no, yes], [], {}, marks)
    assert body[0][2].startswith("**") and body[2][2].endswith("(≈)")


def test_video_tables_and_verdicts_show_the_thesis_regime_beside_ours(tmp_path):
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(tracking_uri=uri)
    exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / "art"))
    for row, ours_add, thesis_add in (("aug_no", 9.25, 31.75), ("aug_yes", 8.5, 27.25)):
        metrics = {"ssf/iou": 70.0, "ssf/add": 5.0, "d10f/add": 6.0}
        for k in (1, 2, 3):
            metrics |= {
                f"video{k}/iou": 80.0,
                f"video{k}/add": ours_add,
                f"video{k}/thesis_iou": 61.5,
                f"video{k}/thesis_add": thesis_add,
                f"video{k}/identity_add": 40.0,
                f"video{k}/identity_iou": 50.0,
            }
        _log_fake(client, exp, row, 0, "FINISHED", metrics, tags={"propagation": "anchored/10"})
    runs = _tables.load_runs(uri, "swifttrack")
    assert _tables.has_thesis_regime(runs)
    view = _tables.thesis_regime_runs(runs)
    assert set(view["metrics.video2/add"]) == {31.75, 27.25}
    assert set(view["metrics.video2/identity_add"]) == {40.0}  # hold: the same in any regime
    out = tmp_path / "report"
    make_tables.main(["--out", str(out), "--tracking-uri", uri, "--seeds", "1",
                      "--bench-csv", str(tmp_path / "none.csv"), "--bundle", "none"])  # fmt: skip
    ours = (out / "table_4_6.md").read_text()
    thesis = (out / "table_4_6_thesis_regime.md").read_text()
    assert ours.startswith("Table 4.6, our default regime:") and "anchored/10" in ours
    assert "31.75" not in ours and "9.25" in ours
    assert thesis.startswith("Table 4.6, the thesis's regime:") and "31.75" in thesis
    assert "propagation: chained, one network pass, no fallback" in thesis
    report = (out / "REPORT.md").read_text()
    assert "| 4.6 (ours) |" in report and "| 4.6 (thesis's regime) |" in report
    assert not (out / "table_4_5_thesis_regime.md").exists()  # pair tables: one regime


def test_a_bundle_ships_a_stores_runs_and_renders_beside_the_users_labelled(tmp_path):
    import bundle
    from mlflow.tracking import MlflowClient

    def store(name: str, fingerprint: str, adds: tuple[float, float]) -> str:
        uri = f"sqlite:///{tmp_path / name}"
        client = MlflowClient(tracking_uri=uri)
        exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / name[:-3]))
        tags = {"dataset_fingerprint": fingerprint, "budget_steps": "300",
                "dataset_root": f"/somewhere/{name}/synthetic_handheld_{fingerprint}"}  # fmt: skip
        for seed in range(3):
            for row, add in zip(("aug_no", "aug_yes"), adds, strict=True):
                m = {"d10f/add": add + 0.125 * seed, "d10f/iou": 70.0, "ssf/add": 2.0}
                _log_fake(client, exp, row, seed, "FINISHED", m, tags=tags)
        _log_fake(client, exp, "aug_no", 9, "FAILED", {"d10f/add": 99.0}, tags=tags)
        return uri

    shipped_uri = store("full.db", "fp_a", (7.5, 6.25))
    runs = bundle.table_runs(shipped_uri)
    assert len(runs) == 6 and set(runs["status"]) == {"FINISHED"}
    assert set(runs["tags.dataset_root"]) == {"synthetic_handheld_fp_a"}  # no machine's paths
    path = bundle.write(runs, tmp_path / "bundles" / "2026-12-21_300steps", note="test")
    back, meta = bundle.load(path)
    assert meta["seeds_per_row"] == {"4.5 aug_no": 3, "4.5 aug_yes": 3}
    assert meta["budget_steps"] == ["300"] and meta["cpu"]["model"] and meta["runs"] == 6
    assert back["tags.seed"].tolist() == runs["tags.seed"].astype(str).tolist()
    assert bundle.newest(tmp_path / "bundles") == path
    mine = store("mine.db", "fp_b", (8.0, 9.0))
    out = tmp_path / "report"
    make_tables.main(["--out", str(out), "--tracking-uri", mine, "--seeds", "3", "--bench-csv",
                      str(tmp_path / "none.csv"), "--bundle", str(path)])  # fmt: skip
    report = (out / "REPORT.md").read_text()
    assert "the shipped reproduction (2026-12-21_300steps), on another dataset than your" in report
    assert "Does each finding of the thesis hold? (Tables 4.3-4.11): your runs" in report
    shipped = (out / "shipped" / "table_4_5.md").read_text()
    assert shipped.startswith("[the shipped reproduction (2026-12-21_300steps)")
    assert "**6.38 ± 0.12**" in shipped  # aug_yes: 6.25, 6.375, 6.5; the best row
    assert "8.12 ± 0.12" in (out / "table_4_5.md").read_text()  # the user's aug_no
    # The same dataset folder in another checkout (another path, so another fingerprint).
    same = bundle.write(runs, tmp_path / "bundles" / "2026-12-22_300steps")
    again = store("again.db", "fp_c", (8.0, 9.0))
    client = MlflowClient(tracking_uri=again)
    for r in client.search_runs([client.get_experiment_by_name("swifttrack").experiment_id]):
        client.set_tag(r.info.run_id, "dataset_root", "/elsewhere/synthetic_handheld_fp_a")
    label = make_tables.bundle_label(
        same, bundle.load(same)[1], _tables.load_runs(again, "swifttrack")
    )
    assert label == "the shipped reproduction (2026-12-22_300steps)"
    # Runs with another crop than the bundle's (or a bundle that does not record it).
    wide = _tables.load_runs(again, "swifttrack").assign(**{"params.data.enlarge": "1.0"})
    for crop, says in (
        (["0.5"], "data.enlarge 0.5; yours 1"),
        ([], "data.enlarge not recorded; yours 1"),
    ):
        label = make_tables.bundle_label(same, {**bundle.load(same)[1], "enlarge": crop}, wide)
        assert f"with another crop than your runs ({says}): compare with care" in label
    assert make_tables.bundle_label(same, {"enlarge": ["1.0"]}, wide).endswith("300steps)")
    # Runs whose videos were tracked with model.reverse beside a bundle tracked without it
    # (a bundle from before the key has no "reverse": without).
    rev = wide.assign(**{"params.model.reverse": "True"})
    for meta in ({"enlarge": ["1.0"]}, {"enlarge": ["1.0"], "reverse": ["False"]}):
        label = make_tables.bundle_label(same, meta, rev)
        assert "its videos tracked without the time-reversal averaging, yours with" in label
    assert make_tables.bundle_label(same, {"enlarge": ["1.0"], "reverse": ["True"]}, rev).endswith(
        "300steps)"
    )
    (path / "meta.json").unlink()
    with pytest.raises(FileNotFoundError, match="meta.json is missing"):
        bundle.load(path)


def test_a_reproduction_in_parts_joins_into_one_bundle(tmp_path):
    """A part bundled on one machine and the store of another join with ``--add``: one line a
    run id, only the budget kept, each part's date and CPU in the meta."""
    import bundle
    from mlflow.tracking import MlflowClient

    def store(name: str, seeds: range, steps: str) -> str:
        uri = f"sqlite:///{tmp_path / name}"
        client = MlflowClient(tracking_uri=uri)
        exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / name[:-3]))
        tags = {"budget_steps": steps, "dataset_root": "/x/synthetic_handheld_fp"}
        for seed in seeds:
            _log_fake(client, exp, "aug_no", seed, "FINISHED", {"d10f/add": 6.0 + seed}, tags=tags)
        return uri

    part = tmp_path / "part1"
    assert bundle.main(["--tracking-uri", store("a.db", range(2), "4000"), "--out", str(part),
                        "--steps", "4000"]) == 0  # fmt: skip
    second = store("b.db", range(2, 3), "4000")
    store_300 = store("c.db", range(3, 4), "300")
    bundle.write(bundle.table_runs(store_300), tmp_path / "part300")
    whole = tmp_path / "whole"
    assert bundle.main(["--tracking-uri", second, "--out", str(whole), "--steps", "4000",
                        "--add", str(part), str(part), str(tmp_path / "part300")]) == 0  # fmt: skip
    runs, meta = bundle.load(whole)
    assert sorted(runs["tags.seed"]) == ["0", "1", "2"] and meta["runs"] == 3
    assert meta["seeds_per_row"] == {"4.5 aug_no": 3} and meta["budget_steps"] == ["4000"]
    assert [p["folder"] for p in meta["parts"]] == ["part1", "part1", "part300"]
    assert meta["parts"][0]["cpu"]["model"]


def test_one_seed_runs_borrow_the_shipped_reproductions_seed_sd(tmp_path):
    """make run trains one seed a row: its tables and verdicts use the bundle's seed sd."""
    import bundle
    from mlflow.tracking import MlflowClient

    def store(name: str, seeds: int, adds: tuple[float, float]) -> str:
        uri = f"sqlite:///{tmp_path / name}"
        client = MlflowClient(tracking_uri=uri)
        exp = client.create_experiment("swifttrack", artifact_location=str(tmp_path / name[:-3]))
        tags = {"dataset_root": "/x/synthetic_handheld_fp", "budget_steps": "300"}
        for seed in range(seeds):
            for row, add in zip(("aug_no", "aug_yes"), adds, strict=True):
                m = {"d10f/add": add + 0.125 * seed, "d10f/iou": 70.0 + seed}
                _log_fake(client, exp, row, seed, "FINISHED", m, tags=tags)
        return uri

    path = bundle.write(bundle.table_runs(store("full.db", 3, (7.5, 6.25))),
                        tmp_path / "bundles" / "2026-12-21_300steps")  # fmt: skip
    out = tmp_path / "report"
    mine = store("mine.db", 1, (8.0, 9.0))
    make_tables.main(["--out", str(out), "--tracking-uri", mine, "--seeds", "1", "--bench-csv",
                      str(tmp_path / "none.csv"), "--bundle", str(path)])  # fmt: skip
    report = (out / "REPORT.md").read_text()
    name = "the shipped reproduction (2026-12-21_300steps)"
    mine = report[report.index("Accuracy tables (Tables 4.3-4.11): your runs") :]
    mine = mine[: mine.index(f"Accuracy tables (Tables 4.3-4.11): {name}")]
    # d10f/add: range 1.00 against the bundle's pooled sd 0.125 (seeds +0, +0.125, +0.25).
    assert "d10f/add: range 1.00 vs sd 0.12" in mine
    assert f"the seed sd is that of the rows of Table 4.5 in {name}" in mine
    verdicts = report[report.index("hold? (Tables 4.3-4.11): your runs") :]
    # sqrt(2) * 0.125 per difference of two rows, a mean difference of 1 mm: 2 seeds.
    assert f"about 2 seeds at {name}'s seed sd" in verdicts.split("\n#")[0]


def test_budget_ranks_says_whether_a_larger_budget_keeps_the_ranking():
    import budget_ranks

    def runs(values: dict[str, list[float]], steps: str) -> pd.DataFrame:
        rows = [
            {"tags.table": "4.10", "tags.row": row, "tags.seed": str(s),
             "tags.budget_steps": steps, "metrics.d10f/add": v, "metrics.s10f/iou": 80.0 - v}
            for row, vs in values.items()
            for s, v in enumerate(vs)
        ]  # fmt: skip
        return pd.DataFrame(rows)

    # 300 steps: a < b < c on ADD, every pair separated; 4000 steps (one seed): b < a < c.
    small = runs({"a": [10.0, 10.1, 10.2], "b": [11.0, 11.2, 11.1], "c": [13, 13.1, 12.9]}, "300")
    large = runs({"a": [9.0], "b": [8.5, 8.4], "c": [12.0]}, "4000")
    found = {f["measure"]: f for f in budget_ranks.compare(small, large)}
    add = found["D-10F ADD mm"]
    assert add["same_best"] is False and add["separated"] == 3 and add["kept"] == 2
    assert add["tau"] == pytest.approx(1 / 3) and add["seeds"] == ((3, 3), (1, 2))
    assert add["small"].startswith("a 10.10") and add["large"].startswith("b 8.45")
    iou = found["S-10F IoU %"]  # higher is better: the same order reversed
    assert iou["small"].startswith("a ") and iou["large"].startswith("b ")
    text = budget_ranks.markdown(list(found.values()), "300", "4000")
    assert "Same best row in 0 of 2" in text and "order 4 of 6 the same way" in text
    assert "(n=3) | b 8.45" in text and "(n=1-2) |" in text  # rows' seeds differ at 4000


def test_the_report_checks_the_shipped_budget_against_the_budget_checks_of_its_data(tmp_path):
    import budget_ranks
    import bundle
    from _report import Report

    def runs(values: dict[str, list[float]], steps: str, table: str = "4.10") -> pd.DataFrame:
        return pd.DataFrame([
            {"tags.table": table, "tags.row": row, "tags.seed": str(s), "tags.budget_steps": steps,
             "tags.dataset_root": "synthetic_handheld_fp", "params.data.enlarge": "1.0",
             "metrics.d10f/add": v, "status": "FINISHED", "run_id": f"{table}{row}{s}{steps}",
             "start_time": "2026-12-25 09:00"}
            for row, vs in values.items() for s, v in enumerate(vs)
        ])  # fmt: skip

    small = runs({"a": [10.0, 10.1, 10.2], "b": [11.0, 11.2, 11.1]}, "300")
    small = pd.concat([small, runs({"x": [1.0, 1.1], "y": [2.0, 2.1]}, "300", "4.5")])
    meta = bundle.meta_of(small)
    checks = tmp_path / "budget_checks"
    bundle.write(runs({"a": [9.0, 9.1], "b": [8.5, 8.4]}, "4000"), checks / "2026-12-25_4_10")
    wide = runs({"a": [1.0], "b": [2.0]}, "4000").assign(**{"params.data.enlarge": "0.5"})
    bundle.write(wide, checks / "2026-12-20_other_crop")  # another crop: not a check of it
    assert [p.name for p, _, _ in budget_ranks.matching_checks(meta, checks)] == ["2026-12-25_4_10"]
    rep = Report(tmp_path)
    budget_ranks.report_section(rep, small, meta, "the shipped reproduction", checks)
    text = "\n".join(rep.md)
    assert "rank the rows as a larger one does? (300 steps): the shipped reproduction" in text
    assert "`2026-12-25_4_10` (4000 steps" in text
    assert "| 4.10 | D-10F ADD mm | a 10.10, b 11.10 (n=3) | b 8.45, a 9.05 (n=2) | no |" in text
    assert "Not checked at the larger budget: Table(s) 4.5." in text
    assert "**Table(s) 4.10: the best row changes with the budget on some measure**" in text
    rep = Report(tmp_path)
    budget_ranks.report_section(rep, small, meta, "it", tmp_path / "none")
    assert "its budget's rankings are not checked" in "\n".join(rep.md)
