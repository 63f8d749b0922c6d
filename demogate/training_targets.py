"""Which release rows a policy may learn from: authority-aware targets and observation masks.

A release keeps every row (what the robot received, under whoever held authority), so training decides per row:

- target: the sent action at this row is something to imitate. Only the authority states named in the config
  qualify (by default HUMAN_DEMO and HUMAN_CORRECTION). A policy's own proposals (POLICY_AUTONOMOUS and the
  requests around a handoff), HUMAN_RECOVERY (the human undoing the policy's mistake, not showing the task),
  stops and resets are masked, and so is a sent action the aligner marked as pad, missing or stale.
- sample: the observation at this row is real. A row whose state or camera streams are pad, missing or stale is
  never an input; it would teach the policy to act on a value the robot did not see.

Masked targets inside an action chunk reach ACT as ``action_is_pad``: its L1 loss and its VAE encoder both skip
them, exactly as they skip the chunk positions past an episode's end.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from schemas.aligned import MASK_KINDS
from schemas.common import AUTHORITY_CODES, AuthorityState

AUTHORITY_KEY = "demogate.authority"


class TargetSelection(BaseModel):
    """Which rows are imitation targets and which are real observations (``conf/train``'s ``targets``)."""

    model_config = ConfigDict(extra="forbid")

    authority: list[AuthorityState] = Field(
        default=[AuthorityState.HUMAN_DEMO, AuthorityState.HUMAN_CORRECTION], min_length=1,
        description="authority states whose sent actions are imitated")
    action_stream: str = "action.sent"
    observation_streams: list[str] = Field(default=["joint_state", "gripper_state", "camera.scene"])
    excluded_masks: list[Literal["pad", "missing", "repeated", "interpolated", "stale"]] = Field(
        default=["pad", "missing", "stale"])


def mask_key(stream: str) -> str:
    """The release feature holding ``stream``'s five masks (``joint_state`` -> ``demogate.mask_joint_state``)."""
    return "demogate.mask_" + stream.replace(".", "_")


@dataclass
class TrainingRows:
    """Per release row (in the order the columns were given): may it be a target, may it be a sample."""

    target: np.ndarray  # bool (N,)
    sample: np.ndarray  # bool (N,)
    # reason -> rows it excludes (a row can be excluded for several reasons, so these need not add up)
    target_excluded: dict[str, int] = field(default_factory=dict)
    sample_excluded: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict:
        return {"rows": int(len(self.target)), "target_rows": int(self.target.sum()),
                "sample_rows": int(self.sample.sum()), "target_excluded": self.target_excluded,
                "sample_excluded": self.sample_excluded}


def _flagged(masks: np.ndarray, kinds: Sequence[str]) -> dict[str, np.ndarray]:
    masks = np.asarray(masks, bool).reshape(len(masks), len(MASK_KINDS))
    return {kind: masks[:, MASK_KINDS.index(kind)] for kind in kinds}


def training_rows(
    authority: np.ndarray,
    stream_masks: dict[str, np.ndarray],
    *,
    selection: TargetSelection,
) -> TrainingRows:
    """Decide target and sample eligibility per row from the release's authority codes and stream masks.

    ``stream_masks`` maps a stream name (``action.sent``, ``joint_state``, ...) to its (N, 5) mask column.
    """
    action_stream, observation_streams = selection.action_stream, selection.observation_streams
    excluded_masks = selection.excluded_masks
    needed = [action_stream, *observation_streams]
    if absent := [s for s in needed if s not in stream_masks]:
        raise ValueError(f"the release has no masks for streams {absent} (has {sorted(stream_masks)})")
    authority = np.asarray(authority).reshape(-1)
    n = len(authority)
    allowed_codes = [AUTHORITY_CODES[s] for s in selection.authority]
    code_name = {code: state.value for state, code in AUTHORITY_CODES.items()}

    target = np.isin(authority, allowed_codes)
    target_excluded = {f"authority:{code_name[int(c)]}": int((authority == c).sum())
                       for c in np.unique(authority[~target])}
    for kind, flagged in _flagged(stream_masks[action_stream], excluded_masks).items():
        if flagged.any():
            target_excluded[f"{action_stream}:{kind}"] = int(flagged.sum())
        target &= ~flagged

    sample = target.copy()  # a row whose own action is not a target starts no chunk
    sample_excluded = {"target not imitable": int((~target).sum())} if (~target).any() else {}
    for stream in observation_streams:
        for kind, flagged in _flagged(stream_masks[stream], excluded_masks).items():
            if flagged.any():
                sample_excluded[f"{stream}:{kind}"] = int(flagged.sum())
            sample &= ~flagged
    assert len(sample) == n
    return TrainingRows(target=target, sample=sample, target_excluded=target_excluded,
                        sample_excluded=sample_excluded)


class MaskedTargets:
    """A LeRobot dataset view whose ``action_is_pad`` also marks non-target actions inside each chunk.

    ``target_by_index`` is indexed by the dataset's absolute ``index`` column; chunk position k of an item at
    absolute index i holds the action of row i + k (LeRobot already pads past the episode's end).
    """

    def __init__(self, dataset, target_by_index: np.ndarray, chunk_size: int):
        self.dataset = dataset
        self.target_by_index = np.asarray(target_by_index, bool)
        self.offsets = np.arange(chunk_size)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i: int) -> dict:
        import torch

        item = self.dataset[i]
        rows = int(item["index"]) + self.offsets
        inside = rows < len(self.target_by_index)
        not_target = np.ones(len(rows), bool)
        not_target[inside] = ~self.target_by_index[rows[inside]]
        item["action_is_pad"] = item["action_is_pad"] | torch.from_numpy(not_target)
        return item
