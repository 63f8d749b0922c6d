"""The executor: same results in the same order whichever runs them; a broken executor fails before any work."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from demogate.errors import InputError
from demogate.executor import ExecutorConfig, ExecutorUnavailable, map_tasks


def square_into(path: str, x: int) -> int:
    with open(path, "a") as f:
        f.write(f"{x}\n")
    return x * x


def die(x: int) -> int:
    if x == 2:
        os._exit(3)  # a worker that dies, not one that raises
    return x


def fail(x: int) -> int:
    if x == 1:
        raise ValueError(f"task {x} is bad")
    return x


def reject(x: int) -> int:
    if x == 1:
        raise InputError("episodes/1/force.parquet", "wrench has 5 columns, not 6", field="wrench")
    return x


_CALLS_IN_THIS_PROCESS = 0


def count_calls(x: int) -> tuple[int, int]:
    """How many tasks this process has run, this one included: what a history-dependent task sees."""
    global _CALLS_IN_THIS_PROCESS
    _CALLS_IN_THIS_PROCESS += 1
    return os.getpid(), _CALLS_IN_THIS_PROCESS


def linger(directory: str, x: int) -> int:
    """Says it started (its pid), waits, then writes what only a worker outliving its stage could write."""
    Path(directory, f"started-{x}").write_text(str(os.getpid()))
    time.sleep(4.0)
    Path(directory, f"late-{x}").write_text("written after the stage was killed")
    return x


def encode_the_same_frames(times: int) -> list[str]:
    """sha256 of one clip of moving blocks x264-encoded ``times`` times in a row in this process: each encode
    finds the heap as the previous ones left it."""
    import hashlib
    import tempfile

    import numpy as np

    from demogate.video import encode_video

    # Moving 8-pixel blocks with a little noise: motion search has real choices to make (pure noise it has not).
    rng = np.random.default_rng(0)
    blocks = rng.integers(0, 255, (1, 16, 20, 3)).repeat(8, axis=1).repeat(8, axis=2)
    moving = np.concatenate([np.roll(blocks, k, axis=2) for k in range(24)])
    frames = np.clip(moving + rng.integers(-8, 8, moving.shape), 0, 255).astype(np.uint8)
    digests = []
    with tempfile.TemporaryDirectory() as scratch:
        for k in range(times):
            path = Path(scratch, f"clip-{k}.mp4")
            encode_video(path, frames, 30, codec="libx264")
            digests.append(hashlib.sha256(path.read_bytes()).hexdigest())
    return digests


CONFIGS = [ExecutorConfig(kind="process", workers=1), ExecutorConfig(kind="process", workers=2),
           ExecutorConfig(kind="ray", workers=2)]


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: f"{c.kind}-{c.workers}")
def test_results_come_back_in_task_order(cfg, tmp_path, capsys):
    log = tmp_path / "log"
    tasks = [(str(log), x) for x in range(5)]
    assert map_tasks(square_into, tasks, cfg, stage="demo") == [0, 1, 4, 9, 16]
    assert sorted(log.read_text().split()) == ["0", "1", "2", "3", "4"]
    assert capsys.readouterr().err.count("[demo] ") == 5  # one progress line per task


@pytest.mark.parametrize("cfg", CONFIGS[1:], ids=lambda c: f"{c.kind}-{c.workers}")
def test_a_dead_worker_fails_the_map(cfg):
    with pytest.raises(Exception) as caught:
        map_tasks(die, [(x,) for x in range(4)], cfg)
    assert not isinstance(caught.value, ExecutorUnavailable)


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: f"{c.kind}-{c.workers}")
def test_a_task_error_is_raised_as_itself(cfg):
    with pytest.raises(ValueError, match="task 1 is bad"):
        map_tasks(fail, [(x,) for x in range(3)], cfg)


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: f"{c.kind}-{c.workers}")
def test_fresh_process_per_task_runs_every_task_in_a_process_that_ran_nothing_else(cfg, capsys):
    results = map_tasks(count_calls, [(x,) for x in range(4)], cfg, stage="demo", fresh_process_per_task=True)
    pids = [pid for pid, _ in results]
    assert [calls for _, calls in results] == [1, 1, 1, 1]
    assert len(set(pids)) == 4 and os.getpid() not in pids  # even one worker never runs a task inline
    assert capsys.readouterr().err.count("[demo] ") == 4


@pytest.mark.parametrize("cfg", CONFIGS[1:], ids=lambda c: f"{c.kind}-{c.workers}")
def test_a_fresh_process_encodes_the_same_frames_to_the_same_bytes_every_time(cfg):
    """x264 reads heap bytes nobody wrote; in a fresh process (KNOWN_HEAP_ENV) they are always the same.
    With KNOWN_HEAP_ENV emptied, the encodes of one process differ and this test fails."""
    results = map_tasks(encode_the_same_frames, [(6,), (6,)], cfg, fresh_process_per_task=True)
    assert len({digest for task in results for digest in task}) == 1


def test_without_fresh_processes_a_worker_carries_its_history():
    """The case the option exists for: one inline worker sees the tasks that ran before."""
    results = map_tasks(count_calls, [(x,) for x in range(3)], ExecutorConfig(kind="process", workers=1))
    calls = [c for _, c in results]
    assert calls == list(range(calls[0], calls[0] + 3)) and {pid for pid, _ in results} == {os.getpid()}


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: f"{c.kind}-{c.workers}")
def test_a_task_error_in_a_fresh_process_is_raised_as_itself(cfg):
    with pytest.raises(ValueError, match="task 1 is bad"):
        map_tasks(fail, [(x,) for x in range(3)], cfg, fresh_process_per_task=True)


@pytest.mark.parametrize("cfg", CONFIGS[1:], ids=lambda c: f"{c.kind}-{c.workers}")
def test_bad_input_found_in_a_worker_reaches_the_stage_naming_file_and_field(cfg):
    with pytest.raises(InputError) as caught:
        map_tasks(reject, [(x,) for x in range(3)], cfg)
    assert (caught.value.file, caught.value.field) == ("episodes/1/force.parquet", "wrench")
    assert str(caught.value).startswith("episodes/1/force.parquet: wrench: wrench has 5 columns")


def test_no_cluster_at_the_address_fails_before_any_work(tmp_path):
    log = tmp_path / "log"
    cfg = ExecutorConfig(kind="ray", workers=2, ray_address="ray://127.0.0.1:9")
    with pytest.raises(ExecutorUnavailable, match=r"params.yaml: executor.ray_address: no Ray cluster answers"):
        map_tasks(square_into, [(str(log), 1)], cfg)
    assert not log.exists()


def test_ray_not_installed_says_so(tmp_path):
    # A fresh interpreter in which `import ray` fails, as on a machine without it.
    code = ("import sys; sys.modules['ray'] = None\n"
            "from demogate.executor import ExecutorConfig, ExecutorUnavailable, map_tasks\n"
            "try:\n"
            "    map_tasks(print, [(1,)], ExecutorConfig(kind='ray', workers=1))\n"
            "except ExecutorUnavailable as e:\n"
            "    print('refused:', e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert "refused: params.yaml: executor.kind: executor.kind=ray but Ray is not installed" in out.stdout
    assert out.stdout.count("1\n") == 0  # the task never ran


@pytest.mark.skipif(not hasattr(os, "pidfd_open"), reason="workers watch their stage through a pidfd (Linux)")
@pytest.mark.parametrize("kind,fresh", [("process", False), ("process", True), ("ray", False)],
                         ids=["forkserver", "spawn", "ray-local"])
def test_workers_die_with_a_killed_stage_and_write_nothing_after_it(tmp_path, kind, fresh):
    # Ray: the local cluster the stage started shares the stage's fate, and its raylet ends the workers leased
    # to the dead driver's job (Ray's own agents take up to a minute more to notice; they run no task).
    code = ("from demogate.executor import ExecutorConfig, map_tasks; from tests.lib.test_executor import linger; "
            f"map_tasks(linger, [({str(tmp_path)!r}, x) for x in range(2)], ExecutorConfig(kind={kind!r}, "
            f"workers=2), fresh_process_per_task={fresh})")
    stage = subprocess.Popen([sys.executable, "-c", code], cwd=Path(__file__).resolve().parents[2])
    try:
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob("started-*"))) < 2:
            assert stage.poll() is None and time.monotonic() < deadline, "the workers never started"
            time.sleep(0.05)
    finally:
        stage.kill()  # SIGKILL: no cleanup runs in the stage
        stage.wait()
    workers = [int(f.read_text()) for f in tmp_path.glob("started-*")]
    time.sleep(5.0)  # past the tasks' end, had they gone on
    assert not list(tmp_path.glob("late-*")), "a worker went on after its stage was killed"
    for pid in workers:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
