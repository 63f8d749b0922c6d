"""Tests of the simulated cell's supervisor: authority transitions, watchdog, stops, E-stop, operator label."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from demogate.sim.episode import EpisodeSimSpec, simulate_episode  # noqa: E402
from demogate.sim.supervisor import (  # noqa: E402
    LEGAL_TRANSITIONS,
    STATE_OWNER,
    IllegalTransition,
    InterventionSpec,
    Supervisor,
)
from schemas.common import AuthorityState as S  # noqa: E402
from schemas.common import SafetyEventKind  # noqa: E402

TRANSITION_KEYS = {"from_state", "to_state", "requester", "approver", "reason", "t", "sent_seq"}
EVENT_KEYS = {"kind", "t", "sent_seq", "code", "detail"}


def _states(ep):
    return [tr["to_state"] for tr in ep.authority_transitions]


def _check_consistent(ep):
    """Shape of every record, and owners per command exactly as the transitions say."""
    n = len(ep.sent.t)
    assert ep.sent.owner.shape == ep.sent.t_ack.shape == ep.sent.deadline.shape == (n,)
    np.testing.assert_allclose(ep.sent.deadline, ep.sent.t + 0.02, atol=1e-12)
    trs = ep.authority_transitions
    assert trs[0]["from_state"] is None and trs[-1]["to_state"] == S.EPISODE_TERMINATED
    for a, b in zip(trs[:-1], trs[1:]):
        assert set(a) == TRANSITION_KEYS
        assert b["from_state"] == a["to_state"]
        assert b["t"] >= a["t"] and b["sent_seq"] >= a["sent_seq"]
    assert trs[-1]["sent_seq"] == n - 1
    for a, b in zip(trs[:-1], trs[1:]):
        if b["to_state"] != S.EPISODE_TERMINATED:
            assert np.all(ep.sent.owner[a["sent_seq"]:b["sent_seq"]] == STATE_OWNER[a["to_state"]]), a
    for e in ep.safety_events:
        assert set(e) == EVENT_KEYS and e["kind"] in {k.value for k in SafetyEventKind}
    assert [e["t"] for e in ep.safety_events] == sorted(e["t"] for e in ep.safety_events)


def test_illegal_transitions_raise():
    sup = Supervisor()
    with pytest.raises(IllegalTransition):
        sup.transition(S.HUMAN_RECOVERY, requester="op", approver="supervisor", reason="x", t=0.0, sent_seq=0)
    sup.start(S.HUMAN_DEMO, requester="op", reason="start")
    assert sup.owner == "human"
    for bad in (S.POLICY_AUTONOMOUS, S.HUMAN_RECOVERY, S.RETURN_PENDING, S.RESET_IN_PROGRESS, S.HUMAN_DEMO):
        with pytest.raises(IllegalTransition):
            sup.transition(bad, requester="op", approver="supervisor", reason="x", t=1.0, sent_seq=5)
    sup.transition(S.PROTECTIVE_STOP, requester="robot_safety", approver="robot_safety", reason="f", t=1.0,
                   sent_seq=5)
    assert sup.owner == "safety"
    with pytest.raises(IllegalTransition):  # a stop never returns into the task
        sup.transition(S.HUMAN_DEMO, requester="op", approver="supervisor", reason="x", t=2.0, sent_seq=6)
    with pytest.raises(IllegalTransition):  # time never runs backwards
        sup.transition(S.EPISODE_TERMINATED, requester="s", approver="s", reason="x", t=0.5, sent_seq=6)
    sup.transition(S.EPISODE_TERMINATED, requester="s", approver="s", reason="x", t=2.0, sent_seq=6)
    assert LEGAL_TRANSITIONS[S.EPISODE_TERMINATED] == frozenset()
    with pytest.raises(IllegalTransition):
        sup.transition(S.RESET_IN_PROGRESS, requester="s", approver="s", reason="x", t=3.0, sent_seq=6)
    assert [tr["to_state"] for tr in sup.transitions] == [S.HUMAN_DEMO, S.PROTECTIVE_STOP, S.EPISODE_TERMINATED]
    assert set(LEGAL_TRANSITIONS) == {None, *S}


@pytest.fixture(scope="module")
def default_episode():
    return simulate_episode(EpisodeSimSpec(render=False))


def test_default_episode_has_two_transitions_and_no_events(default_episode):
    ep = default_episode
    _check_consistent(ep)
    trs = ep.authority_transitions
    assert len(trs) == 2
    assert trs[0] == {"from_state": None, "to_state": S.HUMAN_DEMO, "requester": "op_a", "approver": "supervisor",
                      "reason": "episode start after clock and config probe", "t": 0.0, "sent_seq": 0}
    assert trs[1]["from_state"] == S.HUMAN_DEMO and trs[1]["to_state"] == S.EPISODE_TERMINATED
    assert trs[1]["reason"] == "success" and trs[1]["sent_seq"] == len(ep.sent.t) - 1
    assert trs[1]["t"] == pytest.approx(max(ep.joint_state.t[-1], ep.sent.t[-1]))
    assert ep.safety_events == []  # nothing projected, no deadline missed
    assert np.all(ep.sent.owner == "human")
    np.testing.assert_allclose(ep.sent.t_ack, ep.sent.t + 0.001, atol=1e-12)
    assert np.all(ep.sent.t_ack <= ep.sent.deadline)
    assert ep.outcome.success and ep.operator_success is True
    assert ep.policy_actions_after_request is None


def test_constraint_rejections_are_one_event_per_run():
    def override(t, q):
        if 0.40 <= t < 0.50 or 0.60 <= t < 0.64:
            q[-1] = 3.5  # beyond the panda's last-joint limit; the TCP stays inside the workspace
        return q

    ep = simulate_episode(EpisodeSimSpec(max_duration_s=1.0, render=False), mapped_override=override)
    _check_consistent(ep)
    rej = [e for e in ep.safety_events if e["kind"] == "constraint_rejection"]
    codes = ep.sent.rejection_code
    starts = [k for k in range(len(codes)) if codes[k] != "none" and (k == 0 or codes[k] != codes[k - 1])]
    assert [e["sent_seq"] for e in rej] == starts and len(starts) >= 2
    assert all(e["code"] == codes[e["sent_seq"]] and e["t"] == ep.sent.t[e["sent_seq"]] for e in rej)


@pytest.fixture(scope="module")
def intervention_episode():
    iv = InterventionSpec()
    return iv, simulate_episode(EpisodeSimSpec(render=False, intervention=iv))


def test_intervention_chain(intervention_episode):
    iv, ep = intervention_episode
    _check_consistent(ep)
    assert _states(ep) == [S.POLICY_AUTONOMOUS, S.INTERVENTION_REQUESTED, S.HUMAN_RECOVERY, S.HUMAN_CORRECTION,
                           S.RETURN_PENDING, S.POLICY_AUTONOMOUS, S.EPISODE_TERMINATED]
    trs = ep.authority_transitions
    seqs = [tr["sent_seq"] for tr in trs]
    assert seqs == sorted(seqs)
    req, rec = trs[1], trs[2]
    assert req["requester"] == "supervisor" and req["t"] == pytest.approx(iv.t_request_s)
    assert rec["t"] - req["t"] == pytest.approx(iv.handoff_latency_s)
    # Policy commands still went out while the human was reaching for the device.
    n_after = ep.policy_actions_after_request
    assert n_after == rec["sent_seq"] - req["sent_seq"] > 0
    assert np.all(ep.sent.owner[req["sent_seq"]:rec["sent_seq"]] == "policy")
    assert ep.sent.owner[rec["sent_seq"]] == "human"
    # The controller accepted the human's first command after authority changed.
    assert ep.sent.t_ack[rec["sent_seq"]] >= rec["t"]
    # The human was off the device under the policy and on it after the handoff.
    dev_t, clutch = ep.device.t, ep.device.clutch
    assert not clutch[(dev_t > 1.0) & (dev_t < req["t"])].any()
    assert clutch[(dev_t > trs[3]["t"]) & (dev_t < trs[4]["t"])].mean() > 0.9
    assert ep.outcome.success  # intervention-assisted success
    assert set(np.unique(ep.sent.owner)) == {"human", "policy"}


def test_policy_drift_is_corrected(intervention_episode, default_episode):
    _, ep = intervention_episode
    base = default_episode
    req_t, corr_t = ep.authority_transitions[1]["t"], ep.authority_transitions[3]["t"]

    def off(t):
        k = np.searchsorted(base.truth.t, t - 1e-9)
        return np.linalg.norm(ep.truth.tcp_pos[k] - base.truth.tcp_pos[k]) * 1e3

    assert off(req_t) > 10.0  # mm off the demonstrated path when the supervisor asks for help
    assert off(corr_t + 0.3) < 3.0


def test_controller_stall_trips_the_watchdog():
    ep = simulate_episode(EpisodeSimSpec(max_duration_s=2.0, render=False, controller_stall=(1.0, 0.2)))
    _check_consistent(ep)
    wd = [e for e in ep.safety_events if e["kind"] == "watchdog"]
    assert len(wd) == 1
    stalled = (ep.sent.t >= 1.0 - 1e-9) & (ep.sent.t < 1.2 - 1e-9)
    assert stalled.sum() == 10
    assert wd[0]["sent_seq"] == int(np.flatnonzero(stalled)[0])
    assert wd[0]["t"] == pytest.approx(ep.sent.deadline[wd[0]["sent_seq"]])
    assert np.all(ep.sent.t_ack[stalled] > ep.sent.deadline[stalled])
    np.testing.assert_allclose(ep.sent.t_ack[stalled], 1.2 + 0.001, atol=1e-9)
    assert np.all(ep.sent.t_ack[~stalled] <= ep.sent.deadline[~stalled])
    assert "10 commands" in wd[0]["detail"]
    # The arm held its last target while the operator kept moving, and caught up afterwards.
    js = ep.joint_state
    speed = np.abs(js.velocity).max(axis=1)
    assert speed[(js.t >= 1.15) & (js.t < 1.2)].max() < 0.2 * speed[(js.t >= 0.9) & (js.t < 1.0)].max()
    assert _states(ep) == [S.HUMAN_DEMO, S.EPISODE_TERMINATED]  # a watchdog is an event, not an authority


def test_protective_stop_inside_successful_episode():
    # A safeguard input trips after the peg is inserted and released, during the retreat.
    ep = simulate_episode(EpisodeSimSpec(render=False, protective_stop_at_s=13.5, stop_reset_s=0.5))
    _check_consistent(ep)
    assert _states(ep) == [S.HUMAN_DEMO, S.PROTECTIVE_STOP, S.RESET_IN_PROGRESS, S.EPISODE_TERMINATED]
    stop = ep.authority_transitions[1]
    assert stop["t"] == pytest.approx(13.5) and stop["reason"].startswith("protective_stop")
    assert ep.authority_transitions[-1]["reason"] == "protective_stop"
    ps = [e for e in ep.safety_events if e["kind"] == "protective_stop"]
    assert len(ps) == 1 and ps[0]["sent_seq"] == stop["sent_seq"] and ps[0]["code"] == "safeguard_input"
    assert ep.outcome.success and ep.outcome.failure is None and ep.operator_success
    held = ep.sent.joint_target[stop["sent_seq"]:]
    assert np.all(ep.sent.owner[stop["sent_seq"]:] == "safety")
    np.testing.assert_array_equal(held, np.broadcast_to(held[0], held.shape))
    k = np.searchsorted(ep.joint_state.t, 13.5 - 1e-9)
    np.testing.assert_allclose(held[0], ep.joint_state.position[k], atol=1e-9)
    # The stop sequence is recorded to its end, past the operator's own plan (14.5 s).
    assert ep.authority_transitions[-1]["t"] == pytest.approx(13.5 + 1.0 + 0.5)


def test_force_protective_stop_ends_the_episode():
    ep = simulate_episode(EpisodeSimSpec(max_duration_s=6.0, render=False, protective_stop_force_n=2.0))
    _check_consistent(ep)
    assert _states(ep) == [S.HUMAN_DEMO, S.PROTECTIVE_STOP, S.EPISODE_TERMINATED]
    ps = [e for e in ep.safety_events if e["kind"] == "protective_stop"]
    assert len(ps) == 1 and ps[0]["code"] == "force_limit"
    k = np.searchsorted(ep.truth.t, ps[0]["t"] - 1e-9)
    assert ep.truth.tool_contact_force_n[k] > 2.0
    assert not ep.outcome.success and ep.outcome.failure == "safety_stop"
    assert ep.joint_state.t[-1] == pytest.approx(ps[0]["t"] + 1.0, abs=0.011)


def test_estop():
    ep = simulate_episode(EpisodeSimSpec(max_duration_s=3.0, render=False, estop_at_s=1.0, stop_hold_s=0.3))
    _check_consistent(ep)
    assert _states(ep) == [S.HUMAN_DEMO, S.SAFE_HOLD, S.EPISODE_TERMINATED]
    hold = ep.authority_transitions[1]
    assert hold["reason"] == "estop" and hold["t"] == pytest.approx(1.0)
    es = [e for e in ep.safety_events if e["kind"] == "estop"]
    assert len(es) == 1 and es[0]["sent_seq"] == hold["sent_seq"]
    assert ep.authority_transitions[-1]["t"] == pytest.approx(1.3)
    ep2 = simulate_episode(EpisodeSimSpec(max_duration_s=3.0, render=False, estop_at_s=1.0,
                                          estop_state="EPISODE_TERMINATED"))
    _check_consistent(ep2)
    assert _states(ep2) == [S.HUMAN_DEMO, S.EPISODE_TERMINATED]
    assert ep2.authority_transitions[-1]["reason"] == "estop" and ep2.sent.t[-1] < 1.0


def test_label_disagreement_flips_the_operator_label():
    spec = EpisodeSimSpec(max_duration_s=0.5, render=False)
    agree = simulate_episode(spec)
    assert agree.operator_success == agree.outcome.success
    flipped = simulate_episode(EpisodeSimSpec(max_duration_s=0.5, render=False, label_disagreement_rate=1.0))
    assert flipped.outcome.success == agree.outcome.success  # the physics is untouched
    assert flipped.operator_success != flipped.outcome.success


def test_spec_validation():
    with pytest.raises(ValueError):
        EpisodeSimSpec(estop_state="PROTECTIVE_STOP")
    with pytest.raises(ValueError):
        EpisodeSimSpec(label_disagreement_rate=1.5)
    with pytest.raises(ValueError):
        EpisodeSimSpec(stop_hold_s=0.001)
    with pytest.raises(ValueError):
        InterventionSpec(requester="policy")
