"""The authority state machine (seed 000 section 4.1): which transitions exist and who owns commands.

The simulator's supervisor enforces it while recording; gate B checks recorded episodes against the same
table, so the two can never disagree about what a legal handoff is.
"""

from __future__ import annotations

from schemas.common import AuthorityState

S = AuthorityState

# Stops and termination are reachable from every active state: an emergency must never be refused because
# of the phase the episode happened to be in.
_ANY_STOP = (S.SAFE_HOLD, S.PROTECTIVE_STOP, S.EPISODE_TERMINATED)

LEGAL_TRANSITIONS: dict[AuthorityState | None, frozenset[AuthorityState]] = {
    None: frozenset({S.HUMAN_DEMO, S.POLICY_AUTONOMOUS}),
    S.HUMAN_DEMO: frozenset(_ANY_STOP),
    S.POLICY_AUTONOMOUS: frozenset({S.INTERVENTION_REQUESTED, *_ANY_STOP}),
    # The policy keeps sending until a human actually holds the device: a request alone moves no authority.
    S.INTERVENTION_REQUESTED: frozenset({S.HUMAN_RECOVERY, *_ANY_STOP}),
    S.HUMAN_RECOVERY: frozenset({S.HUMAN_CORRECTION, *_ANY_STOP}),
    S.HUMAN_CORRECTION: frozenset({S.RETURN_PENDING, *_ANY_STOP}),
    # A pending return can be declined, which leaves the human correcting.
    S.RETURN_PENDING: frozenset({S.POLICY_AUTONOMOUS, S.HUMAN_CORRECTION, *_ANY_STOP}),
    # Leaving a hold or a protective stop back into the task is not modelled: recovery is a reset, a
    # person's job outside the learning data.
    S.SAFE_HOLD: frozenset({S.RESET_IN_PROGRESS, S.EPISODE_TERMINATED}),
    S.PROTECTIVE_STOP: frozenset({S.RESET_IN_PROGRESS, S.EPISODE_TERMINATED}),
    S.RESET_IN_PROGRESS: frozenset({S.EPISODE_TERMINATED}),
    S.EPISODE_TERMINATED: frozenset(),
}

OWNERS = ("human", "policy", "safety")

# RETURN_PENDING stays human until the policy's first command is accepted; INTERVENTION_REQUESTED stays
# policy for the same reason in the other direction (those are the policy actions the audit counts).
STATE_OWNER: dict[AuthorityState, str] = {
    S.HUMAN_DEMO: "human",
    S.POLICY_AUTONOMOUS: "policy",
    S.INTERVENTION_REQUESTED: "policy",
    S.HUMAN_RECOVERY: "human",
    S.HUMAN_CORRECTION: "human",
    S.RETURN_PENDING: "human",
    S.SAFE_HOLD: "safety",
    S.PROTECTIVE_STOP: "safety",
    S.EPISODE_TERMINATED: "safety",
    S.RESET_IN_PROGRESS: "safety",
}
