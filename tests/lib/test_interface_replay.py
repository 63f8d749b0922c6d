"""Interface replay against the controller stub: serialization, units, sequence, deadline, age."""

from __future__ import annotations

import numpy as np

from demogate.interface_replay import (
    CONTRACT_UNITS,
    CommandMessage,
    ControllerStub,
    decode,
    encode,
    replay_interface,
)


def _msg(seq=1, t=10.0, deadline=10.04, units=None, target=(0.1, -0.2, 1.0 / 3.0)):
    return CommandMessage(seq=seq, t_sent=t, deadline=deadline, joint_target=target, gripper_target=0.5,
                          units=dict(units or CONTRACT_UNITS))


def test_messages_round_trip_bit_exactly():
    msg = _msg(target=(np.pi, -1e-300, 0.1 + 0.2))
    assert decode(encode(msg)) == msg


def test_the_stub_accepts_a_fresh_message_in_order():
    stub = ControllerStub(max_age_s=0.04)
    assert stub.receive(encode(_msg(seq=1)), 10.005).accepted
    assert stub.receive(encode(_msg(seq=2, t=10.02, deadline=10.06)), 10.025).accepted


def test_the_stub_refuses_each_broken_rule():
    cases = {
        "units": (_msg(units={**CONTRACT_UNITS, "joint_target": "deg"}), 10.005),
        "deadline": (_msg(), 10.05),
        "stale": (_msg(deadline=11.0), 10.5),
        "non_finite": (_msg(target=(0.0, float("nan"), 0.0)), 10.005),
    }
    for code, (msg, t_arrival) in cases.items():
        decision = ControllerStub(max_age_s=0.04).receive(encode(msg), t_arrival)
        assert decision.code == code, (code, decision)
    stub = ControllerStub(max_age_s=0.04)
    assert stub.receive(encode(_msg(seq=5)), 10.005).accepted
    assert stub.receive(encode(_msg(seq=5)), 10.006).code == "seq"  # a repeat is not a new command
    assert stub.receive(b"{not json", 10.007).code == "undecodable"


def _sent(n=20, period=0.02):
    t = 100.0 + np.arange(n) * period
    return {"seq": np.arange(n), "t_event": t, "deadline": t + 2 * period,
            "joint_target": np.linspace(0, 1, n)[:, None] * np.ones((n, 7)), "gripper_target": np.zeros(n)}


def test_a_clean_recording_replays_without_findings():
    sent = _sent()
    result = replay_interface(sent, sent["t_event"] + 0.003, max_age_s=0.04)
    assert (result.round_trip_mismatches, result.executed_but_refused, result.unacknowledged) == (0, 0, 0)


def test_commands_executed_past_their_deadline_are_found():
    sent = _sent()
    t_ack = sent["t_event"] + 0.003
    t_ack[8:11] = sent["t_event"][8:11] + 0.2  # a stalled controller takes three commands 200 ms late
    t_ack[15] = np.nan  # and never takes one
    result = replay_interface(sent, t_ack, max_age_s=0.04)
    assert result.executed_but_refused == 3 and result.first_executed_but_refused == 8
    assert result.refused == {"deadline": 3} and result.unacknowledged == 1
