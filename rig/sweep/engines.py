"""Where a sweep's batches run: a local process pool (default) or Ray core tasks.

Runs go in batches so that a worker's start-up and imports, and the per-task overhead of the
engine (about 1 ms for a Ray task), are paid per batch and not per 0.1 s run. Both engines run
the same batches through the same `rig.sweep.worker.run_batch`, and the sweep orders results by
run id, so results.csv does not depend on the engine, the worker count or completion order.
"""
from __future__ import annotations

import math
import multiprocessing
import os
import threading
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from rig.config.files import ConfigFiles
from rig.sweep.plan import Task
from rig.sweep.worker import Evaluate, OnCrash, run_batch

MAX_BATCH = 25            # runs per batch at most (progress granularity, load balance at the end)
BATCHES_PER_WORKER = 4    # at least this many batches per worker when there are enough runs
RAY_MAX_RETRIES = 3       # a batch whose worker process died is run again this many times
RAY_INFLIGHT_PER_CPU = 2  # backpressure: batches submitted ahead of the results, per CPU
RAY_INSTALL = "pip install 'rig[ray]'  (or: pip install ray)"

Batch = list[tuple[str, Any, float]]


class EngineError(Exception):
    """The engine cannot run (not installed, cannot connect): one line for the user."""


@dataclass(frozen=True)
class Job:
    """What every batch needs besides its tasks (plain data and module-level functions: pickles)."""

    files: ConfigFiles
    evaluate: Evaluate
    log_dir: str | None = None
    on_crash: OnCrash | None = None


def default_jobs() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def make_batches(tasks: Sequence[Task], workers: int) -> list[list[Task]]:
    """Longest runs first (the last batches are short, so workers finish together), in batches of
    at most MAX_BATCH and at least BATCHES_PER_WORKER per worker."""
    if not tasks:
        return []
    order = sorted(tasks, key=lambda t: -t.weight)
    size = max(1, min(MAX_BATCH, math.ceil(len(order) / (max(1, workers) * BATCHES_PER_WORKER))))
    return [order[i:i + size] for i in range(0, len(order), size)]


def _run(job: Job, tasks: list[Task]) -> Batch:
    # a Ray node of another machine has no copy of the config directory: the job carries its files
    with job.files.localized() as files:
        return run_batch(files, tasks, job.evaluate, job.log_dir, job.on_crash)


class LocalEngine:
    """A process pool, one worker per core (``jobs`` 1: in this process, no pool)."""

    name = "local"

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = max(1, jobs or default_jobs())

    def run(self, job: Job, tasks: Sequence[Task], on_batch: Callable[[Batch], None]) -> None:
        workers = min(self.jobs, len(tasks))
        batches = make_batches(tasks, workers)
        if workers <= 1:
            for batch in batches:
                on_batch(_run(job, batch))
            return
        with ProcessPoolExecutor(workers, mp_context=pool_context()) as pool:
            pending = {pool.submit(_run, job, b) for b in batches}
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        on_batch(f.result())
            except BrokenProcessPool as exc:
                for f in pending:
                    f.cancel()
                raise EngineError(f"a sweep worker process died ({exc}); the finished runs are kept") from None
            except BaseException:
                for f in pending:
                    f.cancel()
                raise


def pool_context() -> multiprocessing.context.BaseContext:
    """fork while this process has one thread: the workers start with the rig already imported
    (its imports, scipy's above all, are most of a worker's start-up). With other threads
    running, forkserver (one server imports the rig, workers fork from it); else spawn."""
    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    if "forkserver" in methods:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["rig.sweep.worker"])
        return ctx
    return multiprocessing.get_context("spawn")


class RayEngine:
    """The same batches as Ray core tasks: on a cluster (``address``) or a local, loopback-only Ray."""

    name = "ray"

    def __init__(self, jobs: int | None = None, address: str | None = None) -> None:
        self.jobs, self.address = jobs, address
        try:
            import ray  # noqa: F401
        except ImportError:
            raise EngineError(f"--engine ray needs Ray, which is not installed: {RAY_INSTALL}") from None

    def _init(self) -> bool:
        import ray
        if ray.is_initialized():
            return False
        opts: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        try:
            if self.address:
                _check_reachable(self.address)
                ray.init(address=self.address, **opts)
            else:
                self._restore_env = _local_ray_env()
                ray.init(address=None, num_cpus=self.jobs or default_jobs(),
                         object_store_memory=100 * 1024 * 1024, **opts)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            self._shutdown_local()
            where = self.address or "a local Ray"
            raise EngineError(f"--engine ray: cannot start or connect to {where}: {str(exc).splitlines()[0]}") \
                from None
        return True

    def _shutdown_local(self) -> None:
        restore, self._restore_env = getattr(self, "_restore_env", None), None
        if restore is not None:
            restore()

    def run(self, job: Job, tasks: Sequence[Task], on_batch: Callable[[Batch], None]) -> None:
        import ray
        started = self._init()
        try:
            cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
            batches = make_batches(tasks, cpus)
            remote = ray.remote(num_cpus=1, max_retries=RAY_MAX_RETRIES)(_run)
            job_ref = ray.put(job)
            limit = cpus * RAY_INFLIGHT_PER_CPU
            queue, inflight = list(reversed(batches)), []
            while queue or inflight:
                while queue and len(inflight) < limit:
                    inflight.append(remote.remote(job_ref, queue.pop()))
                done, inflight = ray.wait(inflight, num_returns=1)
                for ref in done:
                    try:
                        batch = ray.get(ref)
                    except ray.exceptions.RayError as exc:
                        raise EngineError(f"a Ray batch failed (after up to {RAY_MAX_RETRIES} retries): "
                                          f"{str(exc).splitlines()[0]}; the finished runs are kept") from None
                    on_batch(batch)
        finally:
            if started:
                ray.shutdown()
                self._shutdown_local()


def _local_ray_env() -> Callable[[], None]:
    """A local Ray on loopback only, with a fresh secret token; returns what puts things back.

    Ray replaces a node address of 127.0.0.1 by the machine's reachable address, and its gRPC
    servers (GCS, raylet, workers) then listen on every interface. Ray's single-machine mode
    (what it uses on macOS and Windows: ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``) keeps the node
    address, and with it every listening socket, on 127.0.0.1. Token authentication
    (``RAY_AUTH_MODE=token``) also turns away other local users' processes. The variables go
    to the Ray processes this one starts; ray_constants read the first one at import, so it is
    set there too.
    """
    import secrets
    import ray._private.ray_constants as ray_constants
    reset = _auth_reset()
    settings = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    if reset is not None:
        settings |= {"RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN": secrets.token_hex(32)}
    saved_env = {k: os.environ.get(k) for k in settings}
    saved_cluster = ray_constants.ENABLE_RAY_CLUSTER
    os.environ.update(settings)
    ray_constants.ENABLE_RAY_CLUSTER = False
    if reset is not None:
        reset()

    def restore() -> None:
        for k, v in saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        ray_constants.ENABLE_RAY_CLUSTER = saved_cluster
        if reset is not None:
            reset()
    return restore


def _auth_reset() -> Callable[[], None] | None:
    """Ray caches the authentication mode and token it read first; this makes it read them again
    (Ray 2.5x+; None where it does not exist: the local Ray then runs without a token)."""
    try:
        from ray._private.authentication_test_utils import reset_auth_token_state
    except ImportError:
        return None
    return reset_auth_token_state


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail fast on a HOST:PORT nobody listens on (Ray itself retries connecting for minutes)."""
    import socket
    target = address.removeprefix("ray://")
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit():
        return                      # "auto", a bare host: leave it to Ray
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise EngineError(f"--address {address}: nothing answers there ({exc.strerror or exc}); "
                          f"is the Ray head running (ray start --head)?") from None


def make_engine(name: str, jobs: int | None, address: str | None):
    if name == "local":
        if address:
            raise EngineError("--address needs --engine ray")
        return LocalEngine(jobs)
    if name == "ray":
        return RayEngine(jobs, address)
    raise EngineError(f"unknown engine {name!r} (local or ray)")
