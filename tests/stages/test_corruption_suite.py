"""The corruption suite: every defect class capture_sim injects is failed by its gate, with its verdict and reason.

One run of `experiment=faults` (one class per episode, plus a loose scene-camera mount in the third
block) through ingest, calibrate, align and gates A-D. The expected table is demogate/corruption_table.py (printed in the README and the release report);
the clean tiny run (tests/stages/test_gates.py) is the quiet case.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from demogate.corruption_table import STREAM_FAULTS
from demogate.io import read_model
from schemas.common import Verdict
from schemas.gates import GateReport
from tests.helpers import compose_params, copy_project, run_stage

SEVERITY = [Verdict.PASS, Verdict.CONDITIONAL, Verdict.QUARANTINE, Verdict.REJECT]


@pytest.fixture(scope="module")
def faults_run(tmp_path_factory) -> Path:
    project = copy_project(tmp_path_factory.mktemp("corruption") / "project")
    compose_params(project, ["experiment=faults"])
    for stage in ("capture_sim", "ingest", "calibrate", "align", "gate_a", "gate_b", "gate_c", "gate_d"):
        run_stage(project, stage)
    return project


def _verdicts(project: Path) -> dict[str, dict[str, tuple[Verdict, set[str]]]]:
    """gate -> episode -> (verdict, reason codes), ingest included."""
    manifest = json.loads((project / "data/raw_store/manifest.json").read_text())
    out = {"ingest": {e["episode_uuid"]: (Verdict(e["verdict"]), {r["code"] for r in e["reasons"]})
                      for e in manifest["episodes"]}}
    for gate in "ABCD":
        report = read_model(project / f"reports/gates/gate_{gate.lower()}.json", GateReport)
        out[gate] = {v.episode_uuid: (v.verdict, {r.code for r in v.reasons}) for v in report.episodes}
    return out


def _injected(project: Path) -> dict[str, list[str]]:
    return {p.stem: [i["kind"] for i in json.loads(p.read_text())["injections"]]
            for p in (project / "data/capture_truth").glob("*.json") if p.stem != "session"}


@pytest.mark.slow
def test_every_injected_class_is_failed_by_its_gate_with_its_verdict_and_reason(faults_run):
    verdicts, injected = _verdicts(faults_run), _injected(faults_run)
    seen = set()
    table = []
    for uuid, kinds in injected.items():
        for kind in kinds:
            expected = STREAM_FAULTS[kind]
            gate, verdict, code = expected.gate, expected.verdict, expected.reason
            got, codes = verdicts[gate][uuid]
            table.append((kind, gate, verdict.value, got.value, code in codes))
            assert code in codes and SEVERITY.index(got) >= SEVERITY.index(verdict), (kind, gate, got, codes)
            seen.add(kind)
    print("\nclass | gate | expected | got | reason found")
    for row in sorted(table):
        print(" | ".join(map(str, row)))
    assert seen == set(STREAM_FAULTS)  # the study injects every stream fault class the table names


@pytest.mark.slow
def test_a_loose_scene_camera_mount_quarantines_only_its_block_after_the_crossing(faults_run):
    verdicts = _verdicts(faults_run)
    session = json.loads((faults_run / "data/capture/session.json").read_text())
    blocks = [b["episode_uuids"] for b in session["blocks"]]
    drifted = {u for u, (_v, codes) in verdicts["C"].items() if "closing_probe_failed" in codes}
    assert drifted and drifted <= set(blocks[2])
    assert blocks[2][0] not in drifted  # the block's first episode ended before the crossing
    assert not drifted & (set(blocks[0]) | set(blocks[1]))
