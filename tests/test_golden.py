"""Issue #7: the golden flights fly exactly as they did before the redesign."""

from __future__ import annotations

import json

import pytest

from tests.golden.flights import HASHES, cases, digest, flight_arrays

WANT = json.loads(HASHES.read_text())


def test_the_golden_set_covers_what_issue_7_asks() -> None:
    names = [n for n, _ in cases()]
    assert len(names) >= 60 and set(names) == set(WANT)
    for part in ("mpc/", "lqg-hold/", "lqg-zero/", "lqg-servo-hold/", "lqg-servo-zero/",
                 "/Nc1/", "/Nc5/", "/ack30", "-resync", "/montecarlo", "/ge_bursty"):
        assert any(part in n for n in names), part


@pytest.mark.slow
@pytest.mark.parametrize("name,over", cases(), ids=[n for n, _ in cases()])
def test_golden_flight_is_bit_identical(name: str, over: dict) -> None:
    assert digest(flight_arrays(over)) == WANT[name], (
        f"{name} flies differently; if that is meant, recompute with "
        "`python -m tests.golden.flights --write` and say why in the commit")
