"""Where the bakes of a batch run: a local pool of worker processes, or tasks on a Ray cluster.

Both executors take picklable tasks and a ``work(task) -> dict`` function (module level, so it
can be sent to another process) and call ``on_done(task, result)`` in the calling process as each
task finishes, in completion order.  ``work`` must catch its own errors and return them in the
result; what an executor reports itself is a worker that died (segfault, out-of-memory kill):
``{"status": "failed", "error": ...}`` for the task it was running, and the batch carries on.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
from collections import deque
from multiprocessing.connection import wait
from typing import Any, Callable

from stainbake.errors import ConfigError
from stainbake.interrupt import die_with_parent

Work = Callable[[Any], dict]
OnDone = Callable[[Any, dict], None]


def crash_result(how: str) -> dict:
    """The result recorded for a task whose worker died while running it."""
    return {"status": "failed",
            "error": f"worker process {how} while baking this asset; bake it alone with "
                     f"`stainbake MODEL --debug` to see why"}


def describe_exit(exitcode: int | None) -> str:
    """'crashed (SIGSEGV)' for a negative (signal) exit code, 'exited with code N' otherwise."""
    if exitcode is not None and exitcode < 0:
        try:
            return f"crashed ({signal.Signals(-exitcode).name})"
        except ValueError:
            return f"crashed (signal {-exitcode})"
    return f"exited with code {exitcode}"


# --------------------------------------------------------------------------- local processes


def _exit_with_parent() -> None:
    """Watch the parent process from a daemon thread and, when it is gone (even SIGKILLed), end
    this worker and every process it started (its process group), so no orphan keeps baking."""
    parent = mp.parent_process()
    if parent is None:
        return

    def watch():
        wait([parent.sentinel])
        _kill_group(os.getpid(), signal.SIGKILL)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="parent-watch").start()


def _kill_group(pgid: int, sig: int) -> None:
    """Signal a worker's process group (the worker and the processes a bake starts in it)."""
    if hasattr(os, "killpg"):
        try:
            os.killpg(pgid, sig)
        except (ProcessLookupError, PermissionError):
            pass


def _worker_main(conn, work: Work, env: dict[str, str]) -> None:
    """A worker: receive a task, run ``work`` on it, send the result back; ``None`` ends it."""
    os.environ.update(env)                          # before Warp initialises CUDA in this process
    if hasattr(os, "setpgrp"):
        os.setpgrp()                                # its own group: stopped together with its children
    signal.signal(signal.SIGINT, signal.SIG_IGN)    # Ctrl-C is the parent's to handle
    die_with_parent()                               # kernel-delivered, whatever kills the parent
    _exit_with_parent()                             # and take this worker's children with it
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        conn.send(work(task))


class _Worker:
    """One spawned worker process and the task it is running (``None`` when idle)."""

    def __init__(self, ctx, work: Work, env: dict[str, str]):
        self.env = env
        self.conn, child_end = ctx.Pipe()
        # not a daemon: a bake may start processes of its own (the pipeline's background stages)
        self.process = ctx.Process(target=_worker_main, args=(child_end, work, env), daemon=False,
                                   name="stainbake-worker")
        self.process.start()
        child_end.close()
        self.task = None

    def give(self, task) -> None:
        self.task = task
        self.conn.send(task)

    def stop(self) -> None:
        try:
            self.conn.send(None)
        except OSError:
            pass
        self.process.join(timeout=5)
        if self.process.is_alive():
            self.kill()
        self.conn.close()

    def kill(self) -> None:
        """End the worker and whatever it started."""
        _kill_group(self.process.pid, signal.SIGTERM)
        self.process.terminate()
        self.process.join()
        _kill_group(self.process.pid, signal.SIGKILL)


def run_local(tasks: list, jobs: int, on_done: OnDone, work: Work,
              worker_env: Callable[[int], dict[str, str]] = lambda slot: {}) -> None:
    """Run ``work`` on every task in up to ``jobs`` spawned processes.

    Each worker bakes one task at a time and is reused for the next.  A worker that dies fails
    only the task it was running (with its signal or exit code) and is replaced, so one crashing
    asset never takes the batch down.  ``worker_env(slot)`` gives environment variables for the
    worker in slot 0..jobs-1 (e.g. its CUDA_VISIBLE_DEVICES).
    """
    if not tasks:
        return
    ctx = mp.get_context("spawn")
    queue = deque(tasks)
    slots = min(max(1, jobs), len(tasks))
    workers: dict[int, _Worker] = {}
    try:
        for slot in range(slots):
            workers[slot] = _Worker(ctx, work, worker_env(slot))
            workers[slot].give(queue.popleft())
        while workers:
            waitables = [w.conn for w in workers.values()] + [w.process.sentinel for w in workers.values()]
            ready = set(wait(waitables))
            for slot, worker in list(workers.items()):
                if worker.conn not in ready and worker.process.sentinel not in ready:
                    continue
                task, result = worker.task, None
                try:
                    if worker.conn.poll():
                        result = worker.conn.recv()
                except (EOFError, OSError):
                    result = None
                if result is None:                       # the process died mid-task
                    worker.process.join()
                    _kill_group(worker.process.pid, signal.SIGKILL)   # and its orphans with it
                    result = crash_result(describe_exit(worker.process.exitcode))
                    worker.conn.close()
                    del workers[slot]
                    if queue:
                        workers[slot] = _Worker(ctx, work, worker.env)
                worker.task = None
                on_done(task, result)
                if slot in workers:
                    if queue:
                        workers[slot].give(queue.popleft())
                    else:
                        workers.pop(slot).stop()
    finally:
        for worker in workers.values():
            worker.kill()
            worker.conn.close()


# --------------------------------------------------------------------------------------- Ray


def _ray_device(device: str) -> str:
    """The Warp device inside a Ray task: the GPU Ray assigned (as cuda:0 of the visible ones)."""
    import ray

    if not device.startswith("cuda"):
        return device
    gpu_ids = ray.get_gpu_ids()
    if not gpu_ids:
        return device
    if os.environ.get("CUDA_VISIBLE_DEVICES"):      # Ray narrowed the visible set to our GPU
        return "cuda:0"
    return f"cuda:{int(gpu_ids[0])}"


def _ray_task(work: Work, task) -> dict:
    if hasattr(task, "on_device"):
        task = task.on_device(_ray_device(task.device))
    return work(task)


def run_ray(tasks: list, address: str | None, on_done: OnDone, work: Work, gpus_per_task: float = 0.0) -> None:
    """Run one Ray task per asset on the cluster at ``address`` (a local Ray instance when None,
    or the one already started with ``ray.init`` in this process).

    Paths in the tasks (model, outputs, cache) must be on a filesystem every node shares.
    ``gpus_per_task`` > 0 reserves that many GPUs per task; such a task runs in a fresh worker
    (``max_calls=1``) so its CUDA context is bound to the GPU Ray assigned it.
    """
    if not tasks:
        return
    try:
        import ray
    except ImportError:
        raise ConfigError("--executor ray needs Ray; install it with pip install 'stainbake[ray]'") from None
    started_here = False
    if not ray.is_initialized():
        try:
            ray.init(address=address, log_to_driver=False, include_dashboard=False)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            where = address or "a local instance"
            raise ConfigError(f"cannot connect to Ray at {where} ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                              f"check --address (e.g. HEAD:6379) and that `ray start --head` runs there") from None
        started_here = True
    gpus = ray.cluster_resources().get("GPU", 0)
    if gpus_per_task > 0 and gpus < gpus_per_task:   # the tasks would wait forever
        if started_here:
            ray.shutdown()
        raise ConfigError(f"the Ray cluster has {gpus:g} GPUs; bake with --device cpu, or start Ray "
                          f"on machines with GPUs (ray start --num-gpus N)")
    options = {"num_cpus": 1, "num_gpus": gpus_per_task, "max_retries": 0}
    if gpus_per_task > 0:
        options["max_calls"] = 1
    remote = ray.remote(**options)(_ray_task)
    try:
        pending = {remote.remote(work, task): task for task in tasks}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                task = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as exc:   # the worker died (crash, OOM kill, node lost)
                    first = (str(exc).strip().splitlines() or [""])[0][:200]
                    result = crash_result(f"failed on Ray ({type(exc).__name__}: {first})")
                on_done(task, result)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started_here:
            ray.shutdown()
