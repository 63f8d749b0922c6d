"""Independent supervisor of the simulated cell: command authority, watchdog and safety events.

The supervisor never produces motion. It owns the authority state machine of seed 000 section 4.1, decides
who owns the next sent command ("human", "policy" or "safety"), watches the controller's acknowledgements
against each command's deadline, and keeps the safety events (seed 000 section 4.2) apart from task
outcomes. All times are true simulation time (s from episode start); the recorder maps them onto clocks.

A transition's `sent_seq` is the index of the first action.sent issued under the new state, so the command
sequence tells exactly which owner each sent command had; the terminal transition points at the last one.
"""

from __future__ import annotations

from dataclasses import dataclass

from schemas.authority import LEGAL_TRANSITIONS, OWNERS, STATE_OWNER
from schemas.common import AuthorityState, SafetyEventKind

S = AuthorityState

class IllegalTransition(ValueError):
    pass


@dataclass(frozen=True)
class InterventionSpec:
    """Scripted human-in-the-loop episode: a drifting policy, a handoff to the human, an optional return.

    The policy is the operator's own plan plus white noise and a drift that grows linearly from
    `policy_drift_start_s` (and again from each return to the policy), so it leaves the plan without any
    single bad command. Times are true episode time; the defaults fit the default operator on the default
    task (request in transport, human through alignment and insertion, policy back for the retreat).
    """

    t_request_s: float = 6.4
    requester: str = "supervisor"  # "supervisor" (a monitor saw the drift) or "operator" (the person asked)
    handoff_latency_s: float = 0.06  # request -> the human holds the device and owns the commands
    # HUMAN_RECOVERY lasts while the human brings the arm back onto the plan: recovery_s of device time with
    # the clutch engaged (a re-clutch pauses it); HUMAN_CORRECTION starts once the arm is back.
    recovery_s: float = 1.0
    t_return_s: float | None = 13.3  # HUMAN_CORRECTION -> RETURN_PENDING; None keeps the human to the end
    return_latency_s: float = 0.1  # RETURN_PENDING -> POLICY_AUTONOMOUS
    policy_noise_mm: float = 0.5  # 1 sigma per axis, per control period
    policy_drift_mm_s: tuple[float, float, float] = (0.0, 12.0, 0.0)  # base frame
    policy_drift_start_s: float = 5.0

    def __post_init__(self):
        if self.requester not in ("supervisor", "operator"):
            raise ValueError(f"intervention requester must be 'supervisor' or 'operator', not {self.requester!r}")
        if self.handoff_latency_s < 0 or self.recovery_s < 0 or self.return_latency_s < 0:
            raise ValueError("intervention latencies and durations must be >= 0")
        correction_from = self.t_request_s + self.handoff_latency_s + self.recovery_s
        if self.t_return_s is not None and self.t_return_s < correction_from:
            raise ValueError("t_return_s falls before the human correction starts")


class Supervisor:
    """Authority state machine plus the safety-event log of one episode."""

    def __init__(self):
        self.state: AuthorityState | None = None
        self.transitions: list[dict] = []
        self.events: list[dict] = []
        self._entered_at: float | None = None
        # Watchdog bookkeeping: commands sent but not yet acknowledged, seq -> deadline.
        self._pending: dict[int, float] = {}
        self._watchdog: dict | None = None  # the open watchdog event, until every late command is acknowledged
        self._late: list[tuple[int, float]] = []  # (seq, lateness s) of the open event
        self._last_code = "none"

    # -- authority ---------------------------------------------------------------------------------

    @property
    def owner(self) -> str:
        if self.state is None:
            raise RuntimeError("supervisor not started")
        return STATE_OWNER[self.state]

    @property
    def terminated(self) -> bool:
        return self.state == S.EPISODE_TERMINATED

    @property
    def entered_at(self) -> float | None:
        """When the current state was entered (true time)."""
        return self._entered_at

    def can(self, to_state: AuthorityState) -> bool:
        return AuthorityState(to_state) in LEGAL_TRANSITIONS[self.state]

    def transition(
        self, to_state: AuthorityState, *, requester: str, approver: str, reason: str, t: float, sent_seq: int
    ) -> dict:
        to_state = AuthorityState(to_state)
        if to_state not in LEGAL_TRANSITIONS[self.state]:
            raise IllegalTransition(f"authority transition {self.state} -> {to_state} is not allowed "
                                    f"(from {self.state} only {sorted(LEGAL_TRANSITIONS[self.state])})")
        if self.transitions and t < self.transitions[-1]["t"]:
            raise IllegalTransition(f"transition to {to_state} at t={t} precedes the previous one")
        if self.transitions and sent_seq < self.transitions[-1]["sent_seq"]:
            raise IllegalTransition(f"transition to {to_state} at sent_seq={sent_seq} precedes the previous one")
        record = {
            "from_state": self.state, "to_state": to_state, "requester": str(requester),
            "approver": str(approver), "reason": str(reason), "t": float(t), "sent_seq": int(sent_seq),
        }
        self.transitions.append(record)
        self.state = to_state
        self._entered_at = float(t)
        return record

    def start(self, state: AuthorityState, *, requester: str, reason: str, t: float = 0.0) -> dict:
        return self.transition(state, requester=requester, approver="supervisor", reason=reason, t=t, sent_seq=0)

    # -- safety events -----------------------------------------------------------------------------

    def event(self, kind: str, t: float, sent_seq: int | None, code: str, detail: str = "") -> dict:
        kind = SafetyEventKind(kind).value
        record = {"kind": kind, "t": float(t), "sent_seq": None if sent_seq is None else int(sent_seq),
                  "code": str(code), "detail": str(detail)}
        self.events.append(record)
        return record

    def note_projection(self, seq: int, t: float, code: str) -> None:
        """One constraint_rejection per run of consecutive projected commands (a change of code starts a
        new run), exactly as the recorder used to derive them from action.sent."""
        code = str(code)
        if code != "none" and code != self._last_code:
            self.event("constraint_rejection", t, seq, code, "proposal projected onto admissible set")
        self._last_code = code

    # -- watchdog ----------------------------------------------------------------------------------

    def note_sent(self, seq: int, deadline: float) -> None:
        self._pending[int(seq)] = float(deadline)

    def note_ack(self, seq: int, t_ack: float) -> None:
        deadline = self._pending.pop(int(seq))
        if t_ack > deadline:
            self._open_watchdog(seq, deadline)
            self._late.append((int(seq), float(t_ack - deadline)))
        if not self._pending:
            self._close_watchdog()

    def check_deadlines(self, t: float) -> None:
        """Called every physics step: a command still unacknowledged after its deadline opens one watchdog
        event, stamped at the deadline it missed (the heartbeat timer fires then, not when it is polled)."""
        if not self._pending:
            return
        seq = min(self._pending)
        deadline = self._pending[seq]
        if t > deadline:
            self._open_watchdog(seq, deadline)

    def _open_watchdog(self, seq: int, deadline: float) -> None:
        if self._watchdog is None:
            self._watchdog = self.event("watchdog", deadline, seq, "ack_deadline_missed",
                                        "controller acknowledgement missed the command deadline")
            self._late = []

    def _close_watchdog(self, never_acked: int = 0) -> None:
        if self._watchdog is None:
            return
        parts = []
        if self._late:
            worst = max(late for _, late in self._late)
            parts.append(f"{len(self._late)} commands acknowledged after their deadline "
                         f"(worst by {worst * 1e3:.0f} ms)")
        if never_acked:
            parts.append(f"{never_acked} commands never acknowledged before the episode ended")
        self._watchdog["detail"] = "; ".join(parts)
        self._watchdog = None
        self._late = []

    def finish(self) -> None:
        """Close an open watchdog at episode end, naming the commands that were never acknowledged."""
        if self._watchdog is not None:
            self._close_watchdog(len(self._pending))

    def sorted_events(self) -> list[dict]:
        return sorted(self.events, key=lambda e: (e["t"], -1 if e["sent_seq"] is None else e["sent_seq"]))


def policy_actions_after_request(transitions: list[dict]) -> int:
    """Policy commands sent between each INTERVENTION_REQUESTED and the human taking over (seed 000 4.1)."""
    total = 0
    for a, b in zip(transitions[:-1], transitions[1:]):
        if a["to_state"] == S.INTERVENTION_REQUESTED:
            # A terminal transition points at the last command sent, not at a first one under a new owner.
            end = b["sent_seq"] + (1 if b["to_state"] == S.EPISODE_TERMINATED else 0)
            total += max(end - a["sent_seq"], 0)
    return total


__all__ = [
    "IllegalTransition",
    "InterventionSpec",
    "LEGAL_TRANSITIONS",
    "OWNERS",
    "STATE_OWNER",
    "Supervisor",
    "policy_actions_after_request",
]
