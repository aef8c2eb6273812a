"""Behaviour unchanged: the reference runs give the same trials as recorded.

On the machine and libraries that recorded them (the fingerprint) every trial,
weight and final state must match bit for bit. Elsewhere the floating-point
libraries may round differently (BLAS kernels are chosen per CPU) and long
runs drift apart, so only what rounding cannot move much is compared there:
the slots and outcomes, and the step counts to within two steps.
"""

from __future__ import annotations

import json

import pytest

from reference_runs import GOLDEN, RUNS, fingerprint, run_summary, ship_summary

GOLD = json.loads(GOLDEN.read_text())
SAME_MACHINE = GOLD["fingerprint"] == fingerprint()


@pytest.mark.parametrize("name", list(RUNS))
def test_reference_run_is_unchanged(name: str) -> None:
    got, want = run_summary(name), GOLD["runs"][name]
    if SAME_MACHINE:
        assert got == want
        return
    assert [t[:2] for t in got["trials"]] == [t[:2] for t in want["trials"]]
    for g, w in zip(got["trials"], want["trials"]):
        assert abs(g[2] - w[2]) <= 2


def test_ship_reference_is_unchanged() -> None:
    got, want = ship_summary(), GOLD["ship"]
    if SAME_MACHINE:
        assert got == want
    else:  # numba's arithmetic is the same everywhere; only the success counts are compared
        assert {c: [r[3] for r in runs] for c, runs in got.items()} == {c: [r[3] for r in runs]
                                                                        for c, runs in want.items()}
