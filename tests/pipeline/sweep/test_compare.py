"""The algorithm comparison's table: read from a validate report, written as CSV and Markdown."""

from __future__ import annotations

import json

from pipeline.sweep.compare import COMPARE_CSV, COMPARE_MD, read_report, write_comparison


def test_a_report_gives_gate_survival_and_responsiveness(tmp_path):
    report = {
        "gate": {"passed": False, "checks": {"sanity:a": True, "monotone:b": False,
                                             "survival:native": False}},
        "survival": {"native": {"policies": {"agent": {"survival_rate": 0.85},
                                             "rule_based": {"survival_rate": 0.9}}}},
        "responsiveness": [{"action_change": 0.4}, {"action_change": 0.2}],
    }
    (tmp_path / "report.json").write_text(json.dumps(report))
    got = read_report(tmp_path)
    assert got == {"gate": "FAILED", "failed_checks": "monotone:b survival:native",
                   "survival": 0.85, "rule": 0.9, "responsiveness": 0.2}


def test_the_table_has_a_row_per_algorithm_and_dashes_for_missing_figures(tmp_path):
    rows = [
        {"algorithm": "ppo", "gate": "passed", "survival": 1.0, "rule": 0.95, "train_s": 412.3,
         "bundle_bytes": 24953, "cycle_us": 61.2, "run_dir": "/x"},
        {"algorithm": "dqn", "gate": "trial failed", "run_dir": "/y"},
    ]
    md = write_comparison(tmp_path, rows)
    lines = md.splitlines()
    assert lines[0].startswith("| algorithm | gate |") and len(lines) == 4
    assert lines[2] == "| ppo | passed | - | 1 | 0.95 | - | 412 | 24953 | 61.2 |"
    assert lines[3].startswith("| dqn | trial failed | -")
    assert (tmp_path / COMPARE_MD).read_text() == md
    csv_lines = (tmp_path / COMPARE_CSV).read_text().splitlines()
    assert csv_lines[0].startswith("algorithm,gate,") and csv_lines[2].endswith(",/y")
