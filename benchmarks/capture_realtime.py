"""Capture realtime factor: simulated seconds per wall second, and the share of time spent rendering.

Both figures come from the same episode run twice in this process, with and without
rendering, so machine noise affects numerator and baseline alike.

    MUJOCO_GL=egl python -m benchmarks.capture_realtime [--size 224] [--fps 30] [--robot panda]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")

from demogate.sim.episode import EpisodeSimSpec, simulate_episode  # noqa: E402


def measure(robot: str, size: int, fps: float, seed: int) -> dict:
    spec = EpisodeSimSpec(robot=robot, seed=seed, camera_fps=fps, image_height=size, image_width=size)
    simulate_episode(replace(spec, render=False, max_duration_s=2.0))  # warm caches (model build, EGL context)
    t0 = time.perf_counter()
    rendered = simulate_episode(spec)
    wall_render = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate_episode(replace(spec, render=False))
    wall_physics = time.perf_counter() - t0
    sim_s = float(rendered.joint_state.t[-1])
    frames = sum(len(t) for t, _ in rendered.cameras.values())
    return {"robot": robot, "cameras": f"2 x {size}x{size} @ {fps:g} fps", "sim_s": sim_s, "frames": frames,
            "wall_s": wall_render, "realtime_factor": sim_s / wall_render,
            "render_share": max(0.0, (wall_render - wall_physics) / wall_render),
            "realtime_factor_no_render": sim_s / wall_physics}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="panda")
    parser.add_argument("--size", type=int, default=224)
    parser.add_argument("--fps", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    r = measure(args.robot, args.size, args.fps, args.seed)
    print(f"capture realtime factor ({r['robot']}, {r['cameras']}, one process): "
          f"{r['realtime_factor']:.2f}x  ({r['sim_s']:.1f} sim s in {r['wall_s']:.1f} wall s, {r['frames']} frames)")
    print(f"rendering share of capture time: {r['render_share']:.0%}  "
          f"(without rendering: {r['realtime_factor_no_render']:.2f}x)")


if __name__ == "__main__":
    main()
