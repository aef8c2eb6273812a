"""Tests for teleop.bench: a tiny smoke run and the not-yet-available benchmarks."""

from __future__ import annotations

import pytest

from teleop import bench


def test_bench_ship_smoke_measures_both_implementations() -> None:
    b = bench.bench_ship(runs=2, trials=5, subset_trials=3, subset_seed_trials=3)
    assert b.full_decisions > 0 and b.subset_decisions > 0
    assert b.full_wall_s > 0 and b.kernel_subset_dps > 0 and b.reference_subset_dps > 0
    assert b.ratio_subset == pytest.approx(b.kernel_subset_dps / b.reference_subset_dps)
    assert b.reference_full_estimate_s == pytest.approx(b.full_decisions / b.reference_subset_dps)


def test_bench_ship_prints_decisions_per_second_and_ratio(capsys: pytest.CaptureFixture[str]) -> None:
    b = bench.bench_ship(runs=1, trials=3, subset_trials=2, subset_seed_trials=2)
    bench._print_ship(b, 1, 3)
    out = capsys.readouterr().out
    assert "decisions/s" in out and "ratio" in out and "reference" in out


def test_bench_peg_smoke_measures_session_against_raw_mj_step() -> None:
    b = bench.bench_peg(control_steps=60, repeats=1)
    assert b.substeps == 25 and b.control_steps == 60
    assert b.session_pps > 0 and b.raw_pps > 0 and b.repeats == 1
    assert b.session_pps_median == b.session_pps and b.raw_pps_median == b.raw_pps  # one run: best is median
    # The baseline is the same physics without the Python around it: it cannot be slower
    # by much (timing noise aside), and the session cannot be free.
    assert 0.05 < b.ratio < 1.5


def test_bench_minutes_applies_to_the_soak_only(capsys: pytest.CaptureFixture[str]) -> None:
    from teleop.cli import main

    assert main(["bench", "peg", "--minutes", "1"]) == 2
    assert "--minutes applies to teleop bench soak only" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.browser
def test_bench_soak_runs_a_short_soak_and_prints_each_figure_against_its_baseline() -> None:
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "teleop.cli", "bench", "soak", "--minutes", "0.5"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    for words in ("RSS:", "after the warm-up", "late or missed control periods", "ratio to the warm-up",
                  "recording:", "100 connect/disconnect cycles", "against the start"):
        assert words in r.stdout, r.stdout
