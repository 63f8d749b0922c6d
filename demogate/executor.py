"""Per-episode work through an executor chosen by config: inline, a local process pool, or Ray.

Every task is a pure function of its arguments that writes only its own output file, so results do not depend
on the executor or the worker count: they are returned in submission order and the stage writes its index from
them. An executor that cannot start (Ray not installed, no cluster at the address) fails before any task is
submitted; a task that raises or a worker that dies fails the whole map, and the stage's ``atomic_outputs``
then leaves no partial output. A pool worker exits when its stage does, even a stage killed outright
(``die_with_stage``), so no worker writes into staging after its stage has gone.

Tasks whose output depends on what their process did before (``fresh_process_per_task``) each get a
process of their own that has run nothing else, with a heap whose unwritten bytes are known: see ``map_tasks``.

A Ray cluster elsewhere (``executor.ray_address: ray://head:10001`` or ``auto``) must see the same paths: the
project directory on a shared filesystem, and the same environment on every node.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import select
import socket
import threading
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Literal

from pydantic import Field

from demogate.errors import InputError
from schemas.common import StrictModel


# glibc fills every block malloc hands out with this byte's complement (and freed ones with the byte). x264, as
# FFmpeg drives it, reads heap memory nobody wrote: the same frames encoded 16 times in a row in one process
# gave up to 14 different bitstreams (different decoded pixels too), and one bitstream every time with this set.
# What a process's heap holds before it writes depends on everything the process did, so fresh processes get it.
KNOWN_HEAP_ENV = {"MALLOC_PERTURB_": "165"}


class ExecutorConfig(StrictModel):
    kind: Literal["process", "ray"] = Field(description="process: a local pool (workers 1 runs inline); ray")
    workers: int = Field(ge=1, description="parallel tasks (a local Ray cluster gets this many CPUs)")
    ray_address: str | None = Field(default=None, description="None: start a local Ray cluster; else connect "
                                                              "(auto, or ray://host:port)")


class ExecutorUnavailable(InputError):
    """The configured executor cannot run here; raised before any work starts (names the config key)."""

    def __init__(self, message: str, field: str = "executor.kind"):
        super().__init__("params.yaml", message, field=field)


def _reachable(address: str, timeout_s: float = 3.0) -> bool:
    """A TCP connect to ``host:port`` (``ray://`` stripped): Ray itself retries an unreachable head for minutes."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s):
            return True
    except (OSError, ValueError):
        return False


def _progress(stage: str | None, done: int, total: int, what: str) -> None:
    if stage is not None:
        from demogate.stage import progress

        progress(stage, done, total, what)


def die_with_stage(stage_pid: int) -> None:
    """A pool worker's initializer: the worker exits as soon as the stage that started it is gone.

    A stage killed outright (SIGKILL, the OOM killer) runs no cleanup, and its workers would otherwise
    go on with their tasks, writing episode files into a staging directory that the next run of the
    stage has meanwhile cleaned and started to fill. The stage is watched through a pidfd (Linux 5.3+),
    which becomes readable when it exits: the parent-death signal would not do, since a forkserver
    worker's parent is the forkserver, which every worker keeps alive. Elsewhere a worker ends when it
    next asks the dead stage for work.
    """
    if not hasattr(os, "pidfd_open"):
        return
    try:
        stage = os.pidfd_open(stage_pid)
    except ProcessLookupError:  # gone already: nobody to work for
        os._exit(1)
    except OSError:  # a kernel without pidfds
        return
    threading.Thread(target=_exit_when_gone, args=(stage,), name="demogate-stage-watch", daemon=True).start()


def _exit_when_gone(pidfd: int) -> None:
    select.select([pidfd], [], [])
    os._exit(1)


def map_tasks(fn: Callable[..., Any], tasks: Sequence[tuple], cfg: ExecutorConfig, *, stage: str | None = None,
              labels: Sequence[str] | None = None, fresh_process_per_task: bool = False) -> list[Any]:
    """``[fn(*args) for args in tasks]`` on the configured executor, results in task order.

    ``fresh_process_per_task``: for tasks whose output depends on the history of the process running them
    (x264 encodes the same frames differently depending on what the heap held before). Each task then runs
    in a new process that exits after it, started with ``KNOWN_HEAP_ENV``: a spawned pool with
    ``max_tasks_per_child=1``, or Ray workers with ``max_calls=1``. Even one worker runs in such a child
    rather than inline, since the caller's own process has a history of its own (imports, renderers,
    earlier maps) that a task must not see.
    """
    labels = list(labels) if labels is not None else [str(i) for i in range(len(tasks))]
    if not tasks:
        return []
    if cfg.kind == "ray":
        return _map_ray(fn, tasks, cfg, stage, labels, fresh_process_per_task)
    if not fresh_process_per_task and (cfg.workers == 1 or len(tasks) == 1):
        results = []
        for i, args in enumerate(tasks):
            results.append(fn(*args))
            _progress(stage, i + 1, len(tasks), labels[i])
        return results
    if fresh_process_per_task:
        # spawn: a child that starts from a bare interpreter, the same history for every task.
        pool_options = dict(mp_context=mp.get_context("spawn"), max_tasks_per_child=1)
    else:
        # forkserver: workers never inherit a parent's threads or open renderers (MuJoCo EGL, torch).
        pool_options = dict(mp_context=mp.get_context("forkserver"))
    # A spawned child takes the environment as it is when the pool starts it, and it starts one per task.
    with _environment(KNOWN_HEAP_ENV if fresh_process_per_task else {}), \
            ProcessPoolExecutor(min(cfg.workers, len(tasks)), initializer=die_with_stage,
                                initargs=(os.getpid(),), **pool_options) as pool:
        futures = [pool.submit(fn, *args) for args in tasks]
        try:
            results = []
            for i, future in enumerate(futures):
                results.append(future.result())  # a worker's exception (or death) is raised here
                _progress(stage, i + 1, len(tasks), labels[i])
            return results
        except BaseException:
            # The map has failed: tasks not yet started would be thrown away, so do not start them.
            pool.shutdown(wait=True, cancel_futures=True)
            raise


@contextlib.contextmanager
def _environment(variables: Mapping[str, str]) -> Iterator[None]:
    """``variables`` set in ``os.environ`` (what new child processes inherit) for the block, then restored."""
    before = {name: os.environ.get(name) for name in variables}
    os.environ.update(variables)
    try:
        yield
    finally:
        for name, value in before.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _start_ray(cfg: ExecutorConfig):
    try:
        import ray
    except ImportError as why:
        raise ExecutorUnavailable(f"executor.kind=ray but Ray is not installed ({why}); pip install ray, or use "
                                  "executor.kind=process") from why
    if ray.is_initialized():  # the caller's own session (e.g. a notebook connected to a cluster)
        return ray, False
    if cfg.ray_address not in (None, "auto") and not _reachable(cfg.ray_address):
        raise ExecutorUnavailable(f"no Ray cluster answers at {cfg.ray_address}", field="executor.ray_address")
    try:
        if cfg.ray_address is None:
            ray.init(num_cpus=cfg.workers, include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        else:
            ray.init(address=cfg.ray_address, log_to_driver=False, configure_logging=False)
    except Exception as why:  # Ray raises ConnectionError, RuntimeError or its own types
        where = cfg.ray_address or "a local cluster"
        raise ExecutorUnavailable(f"executor.kind=ray: cannot start or reach {where}: {why}",
                                  field="executor.ray_address" if cfg.ray_address else "executor.kind") from why
    return ray, True


def _map_ray(fn, tasks, cfg: ExecutorConfig, stage: str | None, labels: list[str],
             fresh_process_per_task: bool) -> list[Any]:
    ray, started_here = _start_ray(cfg)
    try:
        # max_retries=0: a crashed worker fails the stage instead of silently re-running an episode.
        # max_calls=1: the worker process exits after its task, so the next task gets a new one.
        fresh = {"max_calls": 1, "runtime_env": {"env_vars": KNOWN_HEAP_ENV}} if fresh_process_per_task else {}
        options = dict(max_retries=0, **fresh)
        remote = ray.remote(**options)(fn)
        refs = [remote.remote(*args) for args in tasks]
        position = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(refs)
        pending, done = list(refs), 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            i = position[ready[0]]
            try:
                results[i] = ray.get(ready[0])
            except ray.exceptions.RayTaskError as why:
                # The task's own exception, re-raised as itself (an InputError keeps its one-line message
                # for the stage); the worker's traceback stays attached as its cause.
                if isinstance(why.cause, BaseException):
                    raise why.cause from why
                raise why.as_instanceof_cause() from None
            done += 1
            _progress(stage, done, len(refs), labels[i])
        return results
    finally:
        if started_here:
            ray.shutdown()
