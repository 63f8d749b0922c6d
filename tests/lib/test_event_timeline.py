"""Gate B's reconstruction: scripted interventions and stalls are found in the record, and cross-checks fire."""

from __future__ import annotations

import numpy as np
import pytest

from demogate.clocks import episode_times
from demogate.event_timeline import deadline_audit, device_events, owner_mismatches, record_events
from demogate.io import column_array, read_model, read_table
from demogate.stage import load_params
from schemas.common import AuthorityState, SafetyEventKind
from schemas.raw import EpisodeRecord, SafetyEvent
from tests.helpers import edited_params

S = AuthorityState


def _record(tmp_path, scenario):
    from stages.capture_sim import CaptureParams, plan_episodes, simulate_and_record

    scenarios = [{"episode": 0, **scenario}] if scenario else []
    cfg = load_params(CaptureParams, edited_params(tmp_path, lambda p: p["capture"].update(scenarios=scenarios)))
    item = plan_episodes(cfg)[0]
    simulate_and_record(cfg, item, 100.0, tmp_path / "capture")
    episode = tmp_path / "capture/episodes" / item["uuid"]
    record = read_model(episode / "episode.json", EpisodeRecord)
    sent = read_table(episode / "action.sent.parquet")
    device = read_table(episode / "teleop.raw.parquet")
    return record, {c: column_array(sent, c) for c in ("seq", "owner", "deadline", "t_ack")}, device


def _ack_host(record, sent):
    return episode_times(record, sent["t_ack"], "controller") + record.t_start


@pytest.fixture(scope="module")
def intervention(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("iv"), {"intervention": {"t_request_s": 6.4}})


@pytest.fixture(scope="module")
def stall(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("stall"), {"controller_stall": [1.0, 0.2]})


def test_the_scripted_intervention_is_found_at_its_time(intervention):
    record, sent, _device = intervention
    transitions = [e for e in record_events(record) if e.kind == "transition"]
    request = next(e for e in transitions if "-> INTERVENTION_REQUESTED" in e.detail)
    assert abs(request.t - 6.4) < 0.03  # one control period
    chain = [e.detail.split(" by ")[0] for e in transitions]
    assert "INTERVENTION_REQUESTED -> HUMAN_RECOVERY" in chain and "HUMAN_CORRECTION -> RETURN_PENDING" in chain
    assert owner_mismatches(record, sent["seq"], sent["owner"]) == []


def test_commands_with_the_wrong_owner_for_their_authority_are_found(intervention):
    record, sent, _device = intervention
    recovery = next(tr for tr in record.authority_transitions if tr.to_state == S.HUMAN_RECOVERY)
    owner = sent["owner"].copy()
    owner[recovery.sent_seq + 3] = "policy"  # a policy command after the human took over
    [problem] = owner_mismatches(record, sent["seq"], owner)
    assert "HUMAN_RECOVERY" in problem and f"seq {recovery.sent_seq + 3}" in problem


def test_a_controller_stall_is_one_reported_run_of_missed_deadlines(stall):
    record, sent, _device = stall
    audit = deadline_audit(record, sent["deadline"], _ack_host(record, sent), 0.1)
    assert audit.misses >= 5 and audit.miss_runs == 1
    assert (audit.unreported_runs, audit.unfounded_watchdogs) == (0, 0)


def test_a_stall_without_its_watchdog_and_a_watchdog_without_a_stall_are_found(stall):
    record, sent, _device = stall
    silent = record.model_copy(update={"safety_events": [e for e in record.safety_events
                                                         if e.kind != SafetyEventKind.WATCHDOG]})
    assert deadline_audit(silent, sent["deadline"], _ack_host(record, sent), 0.1).unreported_runs == 1
    spurious = record.model_copy(update={"safety_events": [*record.safety_events, SafetyEvent(
        kind=SafetyEventKind.WATCHDOG, t_event=record.t_start + 9.0, code="ack_deadline_missed")]})
    assert deadline_audit(spurious, sent["deadline"], _ack_host(record, sent), 0.1).unfounded_watchdogs == 1


def test_a_clean_episode_misses_no_deadline_and_clutch_changes_are_read(intervention, tmp_path):
    record, sent, device = _record(tmp_path, None)
    audit = deadline_audit(record, sent["deadline"], _ack_host(record, sent), 0.1)
    assert (audit.misses, audit.unreported_runs, audit.unfounded_watchdogs) == (0, 0, 0)
    clutch = column_array(device, "clutch")
    events = device_events(episode_times(record, column_array(device, "t_event"), "device"), clutch,
                           column_array(device, "mode"))
    changes = [e for e in events if e.kind.startswith("clutch")]
    assert len(changes) == int(np.sum(clutch[1:] != clutch[:-1])) >= 1
    assert all(0 <= e.t <= record.t_end - record.t_start + 1 for e in events)
