"""Reconstruct an episode's event timeline from its recorded streams and check the streams agree with it.

Gate B's question is whether the dry capture can be told back from the record alone: device clutch
and mode changes from teleop.raw, authority transitions and safety events from the episode record,
command ownership and acknowledgements from action.sent. The cross-checks are the ones a replay
relies on: every authority interval's commands carry that authority's owner, and every missed
controller deadline is answered by a watchdog event (and no watchdog fires without one).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.authority import STATE_OWNER
from schemas.common import AuthorityState, SafetyEventKind


@dataclass(frozen=True)
class TimelineEvent:
    t: float  # episode time, s (host clock)
    source: str  # teleop.raw | authority | safety | action.sent
    kind: str
    detail: str


def device_events(t: np.ndarray, clutch: np.ndarray, mode: np.ndarray) -> list[TimelineEvent]:
    events = []
    for i in np.flatnonzero(clutch[1:] != clutch[:-1]) + 1:
        events.append(TimelineEvent(float(t[i]), "teleop.raw", "clutch_engaged" if clutch[i] else "clutch_released",
                                    f"device seq row {i}"))
    for i in np.flatnonzero(mode[1:] != mode[:-1]) + 1:
        events.append(TimelineEvent(float(t[i]), "teleop.raw", "mode_change", f"{mode[i - 1]} -> {mode[i]}"))
    return events


def record_events(record) -> list[TimelineEvent]:
    events = [TimelineEvent(tr.t_event - record.t_start, "authority", "transition",
                            f"{tr.from_state} -> {tr.to_state} by {tr.requester}, approved by {tr.approver}: "
                            f"{tr.reason} (sent seq {tr.sent_seq})")
              for tr in record.authority_transitions]
    events += [TimelineEvent(ev.t_event - record.t_start, "safety", str(ev.kind), f"{ev.code} {ev.detail}".strip())
               for ev in record.safety_events]
    return events


def owner_mismatches(record, sent_seq: np.ndarray, owner: np.ndarray) -> list[str]:
    """Commands whose owner is not that of the authority state they were sent in.

    A transition's ``sent_seq`` is the number of commands sent before it, so the commands of state i
    are those with seq in [sent_seq_i, sent_seq_i+1). The terminal state owns no commands.
    """
    problems = []
    transitions = [tr for tr in record.authority_transitions if tr.sent_seq is not None]
    for i, tr in enumerate(transitions):
        if tr.to_state == AuthorityState.EPISODE_TERMINATED:
            continue
        end = transitions[i + 1].sent_seq if i + 1 < len(transitions) else int(sent_seq.max(initial=-1)) + 1
        inside = (sent_seq >= tr.sent_seq) & (sent_seq < end)
        want = STATE_OWNER[tr.to_state]
        wrong = inside & (owner != want)
        if wrong.any():
            first = int(sent_seq[np.flatnonzero(wrong)[0]])
            problems.append(f"{int(wrong.sum())} commands sent in {tr.to_state} (owner {want}) carry another owner, "
                            f"first at seq {first} ({owner[np.flatnonzero(wrong)[0]]})")
    return problems


@dataclass(frozen=True)
class DeadlineAudit:
    misses: int  # commands acknowledged after their deadline, or never
    miss_runs: int  # runs of consecutive missed commands (one stall is one run)
    unreported_runs: int  # runs with no watchdog event inside them (within the tolerance)
    unfounded_watchdogs: int  # watchdog events with no run near them


def deadline_audit(record, deadline: np.ndarray, t_ack_host: np.ndarray, tolerance_s: float) -> DeadlineAudit:
    """Deadlines against acknowledgements (host clock), and watchdog events against runs of misses.

    A supervisor raises one watchdog for a stall, not one per late command, so misses are grouped
    into runs of consecutive commands. The last command of an episode may stay unacknowledged:
    nothing follows it.
    """
    missed = ~np.isfinite(t_ack_host) | (t_ack_host > deadline)
    if missed.size and not np.isfinite(t_ack_host[-1]):
        missed[-1] = False
    idx = np.flatnonzero(missed)
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if idx.size else []
    spans = [(deadline[r[0]] - tolerance_s, deadline[r[-1]] + tolerance_s) for r in runs]
    watchdogs = [ev.t_event for ev in record.safety_events if ev.kind == SafetyEventKind.WATCHDOG]
    unreported = sum(not any(lo <= w <= hi for w in watchdogs) for lo, hi in spans)
    unfounded = sum(not any(lo <= w <= hi for lo, hi in spans) for w in watchdogs)
    return DeadlineAudit(int(missed.sum()), len(runs), int(unreported), int(unfounded))
