"""Results files: the paper-layout Markdown table, the CSV, JSON, averages and failed sequences."""

from __future__ import annotations

import csv
import io
import json

import pytest

from autoloop.eval.published import BENCHMARKS, PUBLISHED_CSV, load_published, paper_column, published_table
from autoloop.eval.results import RunResult, SequenceResult, TrialResult, csv_text, markdown_table, write_results


def _seq(dataset, name, ates, fps=2.0):
    s = SequenceResult(name=name, column=paper_column(dataset, name))
    for k, a in enumerate(ates):
        if a is None:
            s.trials.append(TrialResult(trial=k, seed=1234 + k, status="failed", reason="EvaluationFailure: NaN poses"))
        else:
            s.trials.append(TrialResult(trial=k, seed=1234 + k, ate=a, ate_stats={"ate_rmse": a}, frames=100,
                                        vo_seconds=100 / fps, fps=fps))
    s.finalize()
    return s


def test_published_csv_matches_the_reference_sheet_counts():
    rows = load_published(PUBLISHED_CSV)
    assert len(rows) == 516
    by_bench = {b.key: {r.method for r in rows if r.benchmark == b.key} for b in BENCHMARKS.values()}
    for methods in by_bench.values():
        assert {"DPVO", "AutoLoop"} <= methods
    assert published_table("kitti", ("DPVO",))["DPVO"]["fps"].value == 48
    assert published_table("euroc", ("AutoLoop",))["AutoLoop"]["MH01"].value == pytest.approx(0.580)
    assert published_table("kitti", ("ORB-SLAM2*",))["ORB-SLAM2*"]["01"].note == "failed"


@pytest.mark.parametrize("dataset, name, column", [
    ("kitti", "00", "00"), ("kitti", "10", "10"), ("euroc", "MH_01_easy", "MH01"), ("euroc", "V1_03_difficult", "V103"),
    ("euroc", "V2_01_easy", "V201"), ("tum", "rgbd_dataset_freiburg1_desk2", "desk2"),
    ("tum", "rgbd_dataset_freiburg1_360", "360"), ("tum", "rgbd_dataset_freiburg2_desk", None),
    ("icl-nuim", "living_room_traj0_frei_png", "lr-kt0"), ("icl-nuim", "office_room_traj3_loop", "of-kt3"),
    ("icl-nuim", "traj2_frei_png", "of-kt2"), ("icl-nuim", "living_room_traj1_loop", "lr-kt1"),
    ("tartanair", "MH004", "MH004"), ("tartanair", "mono/ME007", "ME007"),
    ("tartanair", "abandonedfactory/abandonedfactory/Easy/P011", None)])
def test_paper_columns(dataset, name, column):
    assert paper_column(dataset, name) == column


@pytest.mark.parametrize("dataset", ["kitti", "euroc", "tum", "icl-nuim", "tartanair"])
def test_every_reader_sequence_maps_to_its_paper_column(dataset):
    """The readers' default sequence names (TartanAir: the test split) cover the paper's columns one to one."""
    from autoloop.data.benchmarks import DATASETS
    from autoloop.data.benchmarks.tartanair_eval import TEST_SEQUENCES

    names = TEST_SEQUENCES if dataset == "tartanair" else DATASETS[dataset].config_class().sequences
    columns = [paper_column(dataset, n) for n in names]
    assert sorted(columns) == sorted(BENCHMARKS[dataset].columns), dict(zip(names, columns))


def test_median_average_and_table_layout():
    run = RunResult(dataset="euroc", weights="dpvo.pth", oracle=False, trials=3, seed=1234, stride=2)
    run.sequences = [_seq("euroc", "MH_01_easy", [0.3, 0.1, 0.2]), _seq("euroc", "V1_01_easy", [0.05, 0.07, 0.04])]
    assert run.sequences[0].median_ate == pytest.approx(0.2)
    # two of the paper's eleven EuRoC sequences: no value for the paper's Avg column, the
    # partial mean only marked with its coverage
    assert run.averages() == {"average": None}
    (mean, k, n), = run.average_coverage().values()
    assert mean == pytest.approx((0.2 + 0.05) / 2) and (k, n) == (2, 11)
    text = markdown_table(run)
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header[0] == "Method" and header[1:12] == list(BENCHMARKS["euroc"].columns)
    assert header[12:] == ["average", "FPS"]
    rows = {ln.split("|")[1].strip(): [c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]}
    assert rows["DPVO (paper)"][1] == "0.087" and rows["AutoLoop (paper)"][12] == "0.097"
    ours = rows["**this run (dpvo.pth)**"]
    assert ours[1] == "0.200" and ours[6] == "0.050" and ours[2] == "-"
    assert ours[12] == "_0.125 (2/11 sequences)_" and ours[13] == "2.0"
    assert "RANDOM" not in text


def test_complete_paper_average_is_unmarked_and_partial_ones_are_in_the_json(tmp_path):
    import numpy as np

    from autoloop.data.benchmarks import DATASETS

    run = RunResult(dataset="tum", weights="dpvo.pth", oracle=False, trials=1, seed=1234, stride=1)
    names = DATASETS["tum"].config_class().sequences
    run.sequences = [_seq("tum", name, [0.01 * (k + 1)]) for k, name in enumerate(names)]
    assert len(run.sequences) == len(BENCHMARKS["tum"].columns)
    assert run.averages()["average"] == pytest.approx(np.mean([0.01 * (k + 1) for k in range(len(names))]))
    assert "sequences)_" not in markdown_table(run)
    run.sequences = run.sequences[:-1]
    data = json.loads(write_results(run, tmp_path)["json"].read_text())
    assert data["averages"] == {"average": None}
    assert data["partial_averages"]["average"]["sequences"] == len(names) - 1


def test_failed_sequence_is_marked_with_reason_and_blocks_the_average(tmp_path):
    run = RunResult(dataset="kitti", weights=None, oracle=False, trials=2, seed=1234, stride=2)
    run.sequences = [_seq("kitti", "00", [1.0, 2.0]), _seq("kitti", "01", [3.0, None])]
    assert run.sequences[1].status == "failed" and "trial 1: EvaluationFailure: NaN poses" in run.sequences[1].reason
    assert run.sequences[1].median_ate is None
    assert run.averages()["average"] is None
    text = markdown_table(run)
    assert "failed[1]" in text and "[1] failed: 01: trial 1: EvaluationFailure: NaN poses" in text
    assert "RANDOM WEIGHTS" in text
    paths = write_results(run, tmp_path)
    data = json.loads(paths["json"].read_text())
    assert data["random_weights"] is True
    assert [s["status"] for s in data["sequences"]] == ["ok", "failed"]
    assert data["sequences"][0]["median_ate"] == pytest.approx(1.5)
    rows = list(csv.DictReader(io.StringIO(paths["csv"].read_text())))
    medians = {r["sequence"]: r for r in rows if r["trial"] == "median"}
    assert float(medians["00"]["ate_rmse"]) == pytest.approx(1.5) and medians["01"]["status"] == "failed"
    assert [r["status"] for r in rows if r["sequence"] == "01" and r["trial"] not in ("median",)] == ["ok", "failed"]
    assert paths["markdown"].read_text() == text
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temporaries


def test_sequences_outside_the_paper_get_their_own_table():
    run = RunResult(dataset="tartanair", weights=None, oracle=True, trials=1, seed=1234, stride=1)
    run.sequences = [_seq("tartanair", "room_loop_000", [0.0007]), _seq("tartanair", "street_000", [0.002])]
    text = markdown_table(run)
    assert "(paper)" not in text and "room_loop_000" in text and "oracle update" in text
    assert run.averages() == {"average": pytest.approx(0.00135)}
    assert "7.00e-04" in text
    assert csv_text(run).count("\n") == 1 + 2 * 2 + 1


def test_fingerprints_differ_by_device_and_precision(tmp_path):
    """A trial's fingerprint (what decides whether a rerun resumes it) holds the device and the
    resolved VO precision, so CPU fp32 and CUDA fp16 trials never end up in one median."""
    import dataclasses

    from autoloop.config import load_config
    from autoloop.eval import EvalConfig
    from autoloop.eval.runner import _fingerprint, compute_precision
    from autoloop.inference import VOConfig

    base = EvalConfig(dataset="tartanair", root=tmp_path)
    vo32 = load_config(VOConfig, "configs/vo/default.yaml", ["precision=fp32"])
    vo16 = dataclasses.replace(vo32, precision="fp16")
    fp = lambda cfg, vo: _fingerprint(cfg, vo, {"stride": 1}, "seq", 10)  # noqa: E731
    assert compute_precision(base, vo32) == "float32"
    assert compute_precision(dataclasses.replace(base, device="cuda"), vo16) == "float16"
    assert fp(base, vo32) == fp(base, vo32)
    assert fp(base, vo32) != fp(dataclasses.replace(base, device="cuda"), vo32)
    assert fp(dataclasses.replace(base, device="cuda"), vo32) != fp(dataclasses.replace(base, device="cuda"), vo16)
    run = RunResult(dataset="kitti", weights="w.pth", oracle=False, trials=1, seed=1234, stride=2, device="cuda",
                    precision="float16")
    assert "device cuda, VO precision float16" in markdown_table(run)


def test_table_reports_relative_ate_and_scale_drift_when_every_trial_has_them():
    seq = _seq("tartanair", "room_loop_000", [0.3, 0.1, 0.2])
    for t, (rel, drift) in zip(seq.trials, [(0.30, 4.0), (0.10, 1.5), (0.20, 2.0)]):
        t.ate_stats.update(extent=1.0, ate_relative=rel, scale_drift=drift)
    partial = _seq("tartanair", "street_loop_001", [0.5, 0.6])
    partial.trials[0].ate_stats.update(ate_relative=0.5, scale_drift=3.0)  # the other trial lacks them
    run = RunResult(dataset="tartanair", weights="w.pth", oracle=False, trials=3, seed=1234, stride=1,
                    sequences=[seq, partial])
    text = markdown_table(run)
    assert "room_loop_000 20.0 % / ×2.00" in text  # medians of the three trials
    assert "street_loop_001 50" not in text
    plain = RunResult(dataset="tartanair", weights="w.pth", oracle=False, trials=1, seed=1234, stride=1,
                      sequences=[_seq("tartanair", "x", [0.1])])
    assert "scale drift" not in markdown_table(plain)
