"""Promotion rule "a validator that misses one of the corrupted fixtures": gates A, B and D self-test.

Each gate corrupts copies of one clean episode with capture_sim's own injectors and runs its own
per-episode checks on them; a fixture that raises nothing fails a blocking check and the gate.
"""

from __future__ import annotations

import os

import pytest

from demogate.io import sha256_file
from schemas.gates import GateReport

EXPECTED = {
    "a": {"sign_flip", "channel_permutation"},
    "b": {"reorder", "clock_offset", "frame_drop"},
    "d": {"nan", "inf", "frozen", "teleport", "velocity_spike", "sent_jump", "stuck_gripper"},
}


def _report(project, gate: str) -> GateReport:
    return GateReport.model_validate_json((project / f"reports/gates/gate_{gate}.json").read_text())


def test_every_fixture_is_caught_on_the_clean_run(tiny_project):
    for gate, fixtures in EXPECTED.items():
        report = _report(tiny_project, gate)
        selftests = {c.name.split(".", 1)[1]: c for c in report.checks if c.name.startswith("validator_selftest.")}
        assert set(selftests) == fixtures, gate
        assert all(c.passed and c.blocks_promotion for c in selftests.values()), gate
        assert report.passed


def test_a_validator_that_misses_its_fixture_rejects_promotion(project_copy, monkeypatch):
    """Gate D's non-finite detector regressed to 'never fires': the nan and inf fixtures expose it."""
    import stages.gate_d as gate_d

    store = project_copy / "data/raw_store"
    before = {p.name: sha256_file(p) for p in store.rglob("*") if p.is_file()}
    monkeypatch.chdir(project_copy)
    monkeypatch.setattr(gate_d, "non_finite", lambda *args, **kwargs: [])
    with pytest.raises(SystemExit) as stopped:
        gate_d.main()
    assert stopped.value.code == 1
    report = _report(project_copy, "d")
    failed = {c.name for c in report.checks if not c.passed}
    assert failed == {"validator_selftest.nan", "validator_selftest.inf"} and not report.passed
    assert "MISSED" in next(c.detail for c in report.checks if c.name == "validator_selftest.nan")
    # The fixtures lived in a temporary directory: the raw store is byte for byte what ingest wrote.
    assert {p.name: sha256_file(p) for p in store.rglob("*") if p.is_file()} == before
    assert not any(name.startswith("demogate-selftest-") for name in os.listdir(os.environ.get("TMPDIR", "/tmp")))


def test_a_fixture_built_on_an_episode_that_already_raises_the_code_proves_nothing():
    """Quiet case: a detector that fires on the clean base as well does not pass its self-test."""
    from demogate.gatekit import Findings
    from demogate.validator_selftest import SelfTestResult, record_selftest

    results = [SelfTestResult("nan", "non_finite", True, ("non_finite",))]
    quiet, noisy = Findings(["e1"]), Findings(["e1"])
    record_selftest(quiet, results, set(), "e1")
    record_selftest(noisy, results, {"non_finite"}, "e1")
    assert quiet.checks[0].passed and not noisy.checks[0].passed
    assert "already raises non_finite" in noisy.checks[0].detail
    assert not noisy.report("D", "t").passed and quiet.report("D", "t").passed
