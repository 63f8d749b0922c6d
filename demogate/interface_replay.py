"""Interface replay: recorded sent commands, serialized, through a controller stub that never actuates.

Each action.sent row becomes the message a controller interface would receive (sequence number,
send time, deadline, joint target and gripper target with their units). The stub decodes it and
applies the interface rules a real controller bridge enforces: the message must survive the wire
unchanged, carry the contract's units, have a sequence number above the last accepted one, and
arrive before its deadline and within the maximum message age. The stub only records its
decisions; it has no connection to anything.

Comparing the stub's decisions with what the recording says the controller did (``t_ack``) finds
commands the cell executed although the interface should have refused them.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import numpy as np

MESSAGE_SCHEMA = "demogate.command_message/1"
CONTRACT_UNITS = {"joint_target": "rad", "gripper_target": "closed_fraction", "time": "s"}


@dataclass(frozen=True)
class CommandMessage:
    seq: int
    t_sent: float  # host clock, s
    deadline: float  # host clock, s
    joint_target: tuple[float, ...]
    gripper_target: float
    units: dict
    schema: str = MESSAGE_SCHEMA


def encode(message: CommandMessage) -> bytes:
    # JSON with repr-exact floats: Python writes the shortest string that reads back to the same double.
    return json.dumps(asdict(message), allow_nan=True, separators=(",", ":")).encode()


def decode(payload: bytes) -> CommandMessage:
    data = json.loads(payload.decode())
    data["joint_target"] = tuple(data["joint_target"])
    return CommandMessage(**data)


@dataclass(frozen=True)
class StubDecision:
    seq: int
    code: str  # "ok", or why the stub refused: undecodable, schema, units, non_finite, seq, deadline, stale
    detail: str

    @property
    def accepted(self) -> bool:
        return self.code == "ok"


class ControllerStub:
    """Accepts or refuses messages by the interface rules; records decisions, moves nothing."""

    def __init__(self, max_age_s: float):
        self.max_age_s = max_age_s
        self.last_seq: int | None = None
        self.decisions: list[StubDecision] = []

    def receive(self, payload: bytes, t_arrival: float) -> StubDecision:
        try:
            msg = decode(payload)
        except (ValueError, TypeError, KeyError) as err:
            return self._decide(-1, "undecodable", str(err))
        if msg.schema != MESSAGE_SCHEMA:
            return self._decide(msg.seq, "schema", msg.schema)
        if msg.units != CONTRACT_UNITS:
            return self._decide(msg.seq, "units", f"{msg.units} != contract {CONTRACT_UNITS}")
        if not (np.all(np.isfinite(msg.joint_target)) and np.isfinite(msg.gripper_target)):
            return self._decide(msg.seq, "non_finite", "non-finite target")
        if self.last_seq is not None and msg.seq <= self.last_seq:
            return self._decide(msg.seq, "seq", f"seq {msg.seq} not above last accepted {self.last_seq}")
        if t_arrival > msg.deadline:
            return self._decide(msg.seq, "deadline", f"arrived {1e3 * (t_arrival - msg.deadline):.1f} ms past its deadline")
        if t_arrival - msg.t_sent > self.max_age_s:
            return self._decide(msg.seq, "stale", f"{1e3 * (t_arrival - msg.t_sent):.1f} ms old")
        self.last_seq = msg.seq
        return self._decide(msg.seq, "ok", "accepted")

    def _decide(self, seq: int, code: str, detail: str) -> StubDecision:
        decision = StubDecision(seq, code, detail)
        self.decisions.append(decision)
        return decision


@dataclass(frozen=True)
class InterfaceReplay:
    messages: int
    round_trip_mismatches: int
    unacknowledged: int  # never acknowledged: the controller did not take them (watchdog territory)
    refused: dict  # stub refusal code -> count, over acknowledged messages
    executed_but_refused: int  # acknowledged by the recorded controller although the stub refused them
    first_executed_but_refused: int | None


def _round_trips(msg: CommandMessage, back: CommandMessage) -> bool:
    return (back.seq == msg.seq and back.t_sent == msg.t_sent and back.deadline == msg.deadline
            and np.array_equal(back.joint_target, msg.joint_target, equal_nan=True)
            and np.array_equal(back.gripper_target, msg.gripper_target, equal_nan=True) and back.units == msg.units)


def replay_interface(sent: dict[str, np.ndarray], t_ack_host: np.ndarray, max_age_s: float) -> InterfaceReplay:
    """``sent``: action.sent columns in sequence (send) order; ``t_ack_host``: each ack on the host clock (NaN: none).

    An acknowledged message reaches the stub at its acknowledgement time, the last moment the
    controller can have taken it; an unacknowledged one is counted, not delivered.
    """
    stub = ControllerStub(max_age_s)
    mismatches = unacked = executed_refused = 0
    first = None
    refused: dict[str, int] = {}
    for i in range(len(sent["seq"])):
        msg = CommandMessage(
            seq=int(sent["seq"][i]), t_sent=float(sent["t_event"][i]), deadline=float(sent["deadline"][i]),
            joint_target=tuple(float(v) for v in sent["joint_target"][i]),
            gripper_target=float(sent["gripper_target"][i]), units=dict(CONTRACT_UNITS),
        )
        payload = encode(msg)
        mismatches += not _round_trips(msg, decode(payload))
        if not np.isfinite(t_ack_host[i]):
            unacked += 1
            continue
        decision = stub.receive(payload, float(t_ack_host[i]))
        if not decision.accepted:
            refused[decision.code] = refused.get(decision.code, 0) + 1
            executed_refused += 1
            first = i if first is None else first
    return InterfaceReplay(len(sent["seq"]), mismatches, unacked, refused, executed_refused, first)
