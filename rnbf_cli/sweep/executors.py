"""Where a sweep's cells run: a local pool of processes, or Ray tasks on a cluster.

Both run the same `cell.run_cell`; they differ only in who schedules it. Each executor yields
outcomes as cells finish and reports how many are running, so the runner's bar and resume
logic are written once.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass

from rnbf_cli.errors import ConfigError
from rnbf_cli.sweep.cell import Cell, Supervisor, run_cell

EXECUTORS = ("local", "ray")
Running = Callable[[int], None]  # told how many cells run now


@dataclass
class LocalExecutor:
    """`jobs` cells at a time on this machine, each command its own process with
    cpu_count // jobs threads, so torch never oversubscribes the cores."""

    jobs: int = 1
    threads: int | None = None

    def __post_init__(self):
        if self.jobs < 1:
            raise ConfigError(f"--jobs must be >= 1 (got {self.jobs})")
        self.threads = self.threads or max(1, (os.cpu_count() or 1) // self.jobs)

    def describe(self) -> dict:
        return {"executor": "local", "jobs": self.jobs, "threads_per_cell": self.threads}

    def run(self, cells: list[Cell], running: Running) -> Iterator[dict]:
        supervisor = Supervisor()
        pool = ThreadPoolExecutor(max_workers=self.jobs)
        pending = {pool.submit(run_cell, c, self.threads, supervisor) for c in cells}
        try:
            while pending:
                running(min(self.jobs, len(pending)))
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    yield f.result()
        finally:
            for f in pending:
                f.cancel()
            supervisor.stop_all()  # an interrupted sweep stops its commands too
            pool.shutdown(wait=True, cancel_futures=True)


@dataclass
class RayExecutor:
    """One Ray task per cell, each asking for `cpus_per_task` CPUs (and a GPU with cuda).

    With `address` (or else RAY_ADDRESS) it joins that cluster (`auto`: the one running on this
    machine), after checking within CONNECT_TIMEOUT_S that the address answers; without, it starts
    a new Ray on this machine, bound to the loopback interface, even when another is running, and
    shuts it down at the end. Cells must see the same paths (a shared file system) and the same
    rnbf version on every node. `describe` says which cluster ran the cells, once they ran."""

    cpus_per_task: int = 1
    gpus_per_task: float = 0.0
    address: str | None = None
    local_cpus: int | None = None  # the CPUs a Ray started here may use (default: all)

    def __post_init__(self):
        if self.cpus_per_task < 1:
            raise ConfigError(f"--cpus-per-task must be >= 1 (got {self.cpus_per_task})")
        self.address = self.address or os.environ.get("RAY_ADDRESS") or None
        self.cluster: dict = {}  # what ray.init connected to (set in run)

    def describe(self) -> dict:
        return {
            "executor": "ray",
            "address": self.address or "local",
            "cpus_per_task": self.cpus_per_task,
            "threads_per_cell": self.cpus_per_task,
            "gpus_per_task": self.gpus_per_task,
            **self.cluster,
        }

    def run(self, cells: list[Cell], running: Running) -> Iterator[dict]:
        ray = _import_ray()
        self._connect(ray)
        self.cluster = {
            "cluster": "joined" if self.address else "started here",
            "gcs_address": ray.get_runtime_context().gcs_address,
            "cluster_cpus": int(ray.cluster_resources().get("CPU", 0)),
        }
        refs = []
        try:
            task = ray.remote(num_cpus=self.cpus_per_task, num_gpus=self.gpus_per_task)(run_cell)
            refs = [task.remote(c, self.cpus_per_task) for c in cells]
            slots = max(1, int(ray.cluster_resources().get("CPU", 1) // self.cpus_per_task))
            while refs:
                running(min(slots, len(refs)))
                done, refs = ray.wait(refs, num_returns=1)
                yield ray.get(done[0])
        finally:
            for r in refs:  # an interrupted sweep: each task stops its command (cell.run_cell)
                ray.cancel(r)
            ray.shutdown()  # stops a Ray started here; only disconnects from a cluster

    def _connect(self, ray) -> None:
        import logging
        import signal

        handler = signal.getsignal(signal.SIGTERM)  # ray.init installs its own; keep rnbf's clean stop
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if self.address:
            check_reachable(self.address)
        try:
            if self.address:
                ray.init(address=self.address, logging_level=logging.WARNING, log_to_driver=False)
            else:
                ray.init(
                    address="local",
                    num_cpus=self.local_cpus or os.cpu_count(),
                    include_dashboard=False,
                    logging_level=logging.WARNING,
                    log_to_driver=False,
                    _node_ip_address="127.0.0.1",
                    object_store_memory=100 * 1024 * 1024,
                )
        except (ConnectionError, RuntimeError, ValueError) as e:
            raise ConfigError(
                f"--executor ray: could not {'join ' + self.address if self.address else 'start Ray'}: "
                f"{str(e).splitlines()[0] if str(e) else type(e).__name__}"
            ) from None
        finally:
            signal.signal(signal.SIGTERM, handler)


CONNECT_TIMEOUT_S = 10.0


def check_reachable(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """A Ray address (host:port, ray://host:port) must answer a TCP connection within `timeout`:
    ray.init would otherwise retry a closed port for minutes. `auto` is Ray's own lookup."""
    import socket

    if address == "auto" or address.startswith("local"):
        return
    hostport = address.split("://", 1)[-1].rstrip("/")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--ray-address {address}: expected host:port, ray://host:port or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as err:
        raise ConfigError(
            f"--ray-address {address}: no Ray answers there within {timeout:g} s "
            f"({err.strerror or type(err).__name__}); is the cluster up?"
        ) from None


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("--executor ray needs Ray: pip install 'rnbf[ray]' (or make setup EXTRAS=ray)") from None
    return ray


def make_executor(
    name: str, jobs: int = 1, cpus_per_task: int = 1, ray_address: str | None = None, device: str = "cpu"
) -> LocalExecutor | RayExecutor:
    if cpus_per_task < 1:
        raise ConfigError(f"--cpus-per-task must be >= 1 (got {cpus_per_task})")
    if name == "local":
        return LocalExecutor(jobs=jobs)
    if name == "ray":
        return RayExecutor(cpus_per_task=cpus_per_task, gpus_per_task=1.0 if device == "cuda" else 0.0, address=ray_address)
    raise ConfigError(f"--executor must be one of {', '.join(EXECUTORS)} (got '{name}')")
