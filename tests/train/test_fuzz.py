"""A fixed slice of the configuration fuzzer (the campaign: ``python -m train.fuzz``,
figures in docs/safety.md)."""

from __future__ import annotations

from train import fuzz


def test_every_fuzzed_configuration_is_refused_by_name_or_runs_safely() -> None:
    rows = fuzz.run(30, seed=0, max_cycles=100)
    accepted = [r for r in rows if not r["refused"]]
    assert accepted and len(accepted) < len(rows)  # the slice exercises both outcomes
    assert not [r for r in rows if fuzz.failed(r)], fuzz.summary(rows)


def test_a_refusal_must_name_a_field() -> None:
    assert fuzz.names_a_field("s_g=1.0 is below the bodies' collision distance")
    assert not fuzz.names_a_field("something went wrong")
    row = {"refused": "something went wrong", "named": False}
    assert fuzz.failed(row)
