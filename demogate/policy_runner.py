"""Action sources for closed-loop rollouts (`demogate.sim.rollout.ActionSource`).

- `ACTActionSource`: a trained ACT checkpoint (`demogate.policy.load_policy`). ``execution="blocking"``
  (default, the stable path) predicts a chunk, executes its first ``n_action_steps`` actions one per frame,
  then predicts again: LeRobot's ``select_action`` queue. ``execution="temporal_ensemble"`` predicts a chunk
  every frame and averages the overlapping predictions with ACT's exponential weights
  (``ACTConfig.temporal_ensemble_coeff``, which needs ``n_action_steps == 1``).
  Blocking execution only looks at the frames it predicts from, so only those are rendered
  (`needs_images`); the frames between are popped from the queue.
- `ReplayActionSource`: a recorded sent-action trajectory, open loop: proves the harness.
- `HoldPoseActionSource`: holds one pose (the home pose by default): a policy that does nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from demogate.lerobot_io import IMAGE_PREFIX, STATE_KEY
from demogate.sim.rollout import PolicyObservation
from demogate.sim.scene import get_robot

Execution = Literal["blocking", "temporal_ensemble"]
EXECUTIONS = ("blocking", "temporal_ensemble")
# The original ACT work's coefficient (LeRobot's ACTTemporalEnsembler docstring).
DEFAULT_TEMPORAL_ENSEMBLE_COEFF = 0.01


class ACTActionSource:
    def __init__(self, policy_dir: str | Path, execution: Execution = "blocking",
                 temporal_ensemble_coeff: float = DEFAULT_TEMPORAL_ENSEMBLE_COEFF, device: str = "cpu",
                 torch_threads: int | None = 1, skip_unused_frames: bool = True):
        """`torch_threads`: intra-op threads while the policy runs (restored after each call; None leaves
        torch's setting). One image at a time gains nothing from more, and on a shared 2-core machine two
        threads made one forward pass ~40x slower (1.1 s against 28 ms). `skip_unused_frames=False`
        renders and preprocesses every frame even when blocking execution ignores it."""
        from lerobot.policies.act.modeling_act import ACTTemporalEnsembler

        from demogate.policy import load_policy

        if execution not in EXECUTIONS:
            raise ValueError(f"execution must be one of {EXECUTIONS}, not {execution!r}")
        self.execution = execution
        self.loaded = load_policy(policy_dir, device=device)
        policy = self.loaded.policy
        config = policy.config
        if execution == "temporal_ensemble":
            config.temporal_ensemble_coeff = float(temporal_ensemble_coeff)
            config.n_action_steps = 1
            policy.temporal_ensembler = ACTTemporalEnsembler(config.temporal_ensemble_coeff, config.chunk_size)
        elif config.temporal_ensemble_coeff is not None:
            raise ValueError(f"{policy_dir}: checkpoint config enables temporal ensembling; ask for it explicitly")
        self.n_action_steps = int(config.n_action_steps)
        self.chunk_size = int(config.chunk_size)
        self.device = device
        self.image_keys = self.loaded.image_keys
        # (C, H, W) the checkpoint was trained on: a rollout at another image size is refused, not resized.
        self.image_shapes = {k: tuple(config.input_features[k].shape) for k in self.image_keys}
        self.cameras = tuple(k[len(IMAGE_PREFIX):] for k in self.image_keys)
        if STATE_KEY not in self.loaded.input_keys:
            raise ValueError(f"{policy_dir}: policy does not read {STATE_KEY}")
        self.torch_threads = torch_threads
        self.skip_unused_frames = skip_unused_frames
        self._last_batch: dict | None = None
        self.queries = 0
        # Every chunk prediction is one forward pass of the ACT model, whichever execution asked for it.
        policy.model.register_forward_hook(self._count_query)

    def _count_query(self, module, args, output) -> None:
        self.queries += 1

    def reset(self, seed: int) -> None:
        self.loaded.policy.reset()
        self.queries = 0
        self._last_batch = None

    def needs_images(self, frame: int) -> bool:
        """Whether the policy predicts at this frame (trial frames count from 0, one `act` per frame):
        select_action's queue of n_action_steps runs empty exactly every n_action_steps frames."""
        if self.execution == "temporal_ensemble" or not self.skip_unused_frames:
            return True
        return frame % self.n_action_steps == 0

    def act(self, obs: PolicyObservation) -> np.ndarray:
        import torch

        if self.needs_images(obs.frame) or self._last_batch is None:
            batch = {STATE_KEY: torch.from_numpy(np.asarray(obs.state, np.float32))}
            for key, cam in zip(self.image_keys, self.cameras):
                if cam not in obs.images:
                    raise ValueError(f"policy reads camera {cam!r}; the observation has {sorted(obs.images)}")
                # LeRobot hands images to policies as float CHW in [0, 1].
                image = torch.from_numpy(obs.images[cam]).permute(2, 0, 1).float().div_(255.0)
                if tuple(image.shape) != self.image_shapes[key]:
                    raise ValueError(f"camera {cam!r} gives {tuple(image.shape)} images (C, H, W); the policy "
                                     f"was trained on {self.image_shapes[key]}")
                batch[key] = image
            self._last_batch = self.loaded.preprocessor(batch)
        # Between predictions select_action pops its queue and never reads the batch it is given.
        threads = torch.get_num_threads()
        if self.torch_threads is not None:
            torch.set_num_threads(self.torch_threads)
        try:
            with torch.inference_mode():
                action = self.loaded.postprocessor(self.loaded.policy.select_action(self._last_batch))
        finally:
            torch.set_num_threads(threads)
        return action.cpu().numpy().reshape(-1).astype(float)


class ReplayActionSource:
    """Replays a sent-action trajectory: at frame time t, the last command sent at or before t."""

    cameras: tuple[str, ...] = ()

    def __init__(self, t: np.ndarray, joint_target: np.ndarray, gripper_target: np.ndarray):
        self.t = np.asarray(t, float)
        self.actions = np.column_stack([np.asarray(joint_target, float), np.asarray(gripper_target, float)])
        if len(self.t) == 0 or len(self.t) != len(self.actions) or np.any(np.diff(self.t) < 0):
            raise ValueError("replay needs a non-empty, time-ordered trajectory with one action per time")
        self.queries = 0

    @classmethod
    def from_episode(cls, episode) -> "ReplayActionSource":
        """From a `demogate.sim.episode.SimEpisode`'s sent stream."""
        return cls(episode.sent.t, episode.sent.joint_target, episode.sent.gripper_target)

    def reset(self, seed: int) -> None:
        self.queries = 0

    def needs_images(self, frame: int) -> bool:
        return False

    def act(self, obs: PolicyObservation) -> np.ndarray:
        k = max(int(np.searchsorted(self.t, obs.t + 1e-9, side="right")) - 1, 0)
        return self.actions[k].copy()


class HoldPoseActionSource:
    """Proposes one fixed pose every frame."""

    cameras: tuple[str, ...] = ()

    def __init__(self, joint_target: np.ndarray, gripper_target: float = 0.0):
        self.action = np.append(np.asarray(joint_target, float), float(gripper_target))
        self.queries = 0

    @classmethod
    def home(cls, robot: str) -> "HoldPoseActionSource":
        return cls(np.asarray(get_robot(robot).home_qpos, float), 0.0)

    def reset(self, seed: int) -> None:
        self.queries = 0

    def needs_images(self, frame: int) -> bool:
        return False

    def act(self, obs: PolicyObservation) -> np.ndarray:
        return self.action.copy()
