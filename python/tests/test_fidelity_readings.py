"""scripts/fidelity-readings.py: the fidelity table's readings from constructed runs."""

import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts/fidelity-readings.py"


def write_run(d: pathlib.Path, wins):
    """A run directory with one evaluation every 10k env steps (+3), win rates `wins`."""
    d.mkdir(parents=True)
    rows = [{"env_steps": 10_000 * k + 3 * (k > 0), "test_win_rate": w} for k, w in enumerate(wins)]
    d.joinpath("metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def readings(root, *args):
    out = subprocess.run([sys.executable, str(SCRIPT), str(root), *args],
                         capture_output=True, text=True, check=True)
    return out.stdout.splitlines()


def test_each_run_reads_its_last_100k_its_maximum_and_its_first_crossings(tmp_path):
    # 21 evaluations to 200k: the last 100k holds the 11 from 100k on.
    a = [0.0] * 5 + [0.5, 0.85, 0.6] + [0.95] * 2 + [0.5] * 11
    b = [0.0] * 10 + [0.8] * 11
    write_run(tmp_path / "5m_vs_6m/vdn/base/seed1", a)
    write_run(tmp_path / "5m_vs_6m/vdn/base/seed2", b)
    lines = readings(tmp_path, "--budget", "200000")
    assert lines[0] == ("5m_vs_6m/vdn/base/seed1: mean 0.500 over the last 100k (11 evaluations), "
                        "max 0.950, first >= 0.8 at 60003, first >= 0.9 at 80003")
    assert lines[1].endswith("max 0.800, first >= 0.8 at 100003, first >= 0.9 never")
    # The seeds' median curve: the mean of two per evaluation, at most (0.95 + 0.0) / 2
    # early and 0.65 from 100k on.
    assert lines[2] == "5m_vs_6m/vdn/base: the maximum of the median curve of 2 seeds 0.650"
    # A crossing after the budget does not count (the evaluation at 50003 is the first
    # at or after a 50k budget, which a run that long makes, so it does); --reach takes
    # other thresholds.
    lines = readings(tmp_path, "--budget", "40000", "--reach", "0.5")
    assert lines[0].endswith("max 0.000, first >= 0.5 never")
    lines = readings(tmp_path, "--budget", "50000", "--reach", "0.5")
    assert lines[0].endswith("max 0.500, first >= 0.5 at 50003")


def test_a_run_short_of_the_budget_says_so(tmp_path):
    write_run(tmp_path / "2s3z/qmix/base/seed1", [0.1] * 5)
    assert readings(tmp_path, "--budget", "200000") == ["2s3z/qmix/base/seed1: short of 200000 env steps"]
