"""Issue #7: the golden flights fly exactly as they did before the redesign."""

from __future__ import annotations

import json

import pytest

from tests.golden.flights import (
    HASHES,
    cases,
    digest,
    fingerprint,
    fingerprint_mismatch,
    flight_arrays,
    load_fingerprints,
)

WANT = json.loads(HASHES.read_text())
PRINTS = load_fingerprints()


def test_the_golden_set_covers_what_issue_7_asks() -> None:
    names = [n for n, _ in cases()]
    assert len(names) >= 60 and set(names) == set(WANT) == set(PRINTS)
    for part in ("mpc/", "lqg-hold/", "lqg-zero/", "lqg-servo-hold/", "lqg-servo-zero/",
                 "/Nc1/", "/Nc5/", "/ack30", "-resync", "/montecarlo", "/ge_bursty"):
        assert any(part in n for n in names), part


@pytest.mark.slow
@pytest.mark.parametrize("name,over", cases(), ids=[n for n, _ in cases()])
def test_golden_flight_is_bit_identical(name: str, over: dict) -> None:
    """Bit for bit where the CPU computes as the hashes' did; else to the fingerprint."""
    arrays = flight_arrays(over)
    if digest(arrays) == WANT[name]:
        return
    why = fingerprint_mismatch(fingerprint(arrays), PRINTS[name])
    assert not why, (
        f"{name} flies differently ({why}); if that is meant, recompute with "
        "`python -m tests.golden.flights --write` and say why in the commit")


def test_the_fingerprint_catches_a_changed_flight() -> None:
    """A fingerprint is not vacuous: a flight with one setting changed fails it."""
    name, over = cases()[0]
    changed = {**over, "mpc": {**over.get("mpc", {}), "qy_theta": 0.081}}
    assert fingerprint_mismatch(fingerprint(flight_arrays(changed)), PRINTS[name])
    assert not fingerprint_mismatch(fingerprint(flight_arrays(over)), PRINTS[name])
