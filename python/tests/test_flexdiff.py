"""clmarl.FlexDiff: the Rust rule's decisions, replayed on an archived run."""

import json
import pathlib
import tomllib

import pytest

from clmarl import FlexDiff

ROOT = pathlib.Path(__file__).resolve().parents[2]
RUN = ROOT / "results/runs/curriculum-1m/8m/cl-marl/base/seed3"


def test_an_archived_runs_evaluations_give_its_recorded_decisions():
    cfg = tomllib.loads((RUN / "config.toml").read_text())
    assert cfg["schedule"] == "flexdiff"
    # Fields the run's rule lacks (added later) take the paper's values, as the Rust
    # reader of old run directories does.
    rule = FlexDiff("paper", **cfg["flexdiff"])
    records = [json.loads(line) for line in (RUN / "metrics.jsonl").read_text().splitlines()]
    assert len(records) == 101
    switches = 0
    for rec in records:
        assert rule.difficulty == rec["difficulty"], rec["cycle"]
        step = rule.observe(rec["cur_win_rate"], rec["cur_norm_return"])
        assert step.decision.replace("_", "") == rec["fd_decision"], rec["cycle"]
        assert step.difficulty == rec["next_difficulty"], rec["cycle"]
        switches += step.difficulty != step.difficulty_before
    assert switches == 3


def test_the_state_reads_as_the_paper_names_it():
    rule = FlexDiff("calibrated")
    assert rule.difficulty == rule.config["d_start"]
    for _ in range(rule.config["window"]):
        step = rule.observe(0.95, 0.9)
    assert step.window_len == rule.config["window"]
    assert step.mu_w == pytest.approx(0.95)
    assert step.m_t == step.momentum
    assert step.tau_h > step.tau_l
    assert step.stable and step.decision == "promote"
    assert rule.difficulty == step.difficulty == step.difficulty_before + 1


def test_bad_fields_and_values_are_refused_with_what_to_do():
    with pytest.raises(ValueError, match="unknown FlexDiff preset 'nope'"):
        FlexDiff("nope")
    with pytest.raises(ValueError, match="unknown FlexDiff field 'windw'; fields: .*window"):
        FlexDiff("paper", windw=5)
    with pytest.raises(ValueError):
        FlexDiff("paper", window=0)
    rule = FlexDiff("paper")
    with pytest.raises(ValueError, match=r"win_rate must be a number in \[0, 1\]"):
        rule.observe(1.5, 0.5)
    with pytest.raises(ValueError, match="norm_return"):
        rule.observe(0.5, float("nan"))
