"""``RayMap``: the parallel map on a Ray cluster (``pip install -e ".[cluster]"``).

With an address it joins that cluster (``ray start --head`` on one machine, ``ray start
--address HEAD:PORT`` on the others); without one it starts a cluster of this machine only, its
services on 127.0.0.1. Each task runs one world (an evaluation's or a dataset's) and writes it
to the job folder itself, so the folder must be on a file system every node sees; a task whose
worker dies is retried by Ray and rewrites the same file, so nothing is lost or counted twice.
Results do not depend on where a task runs: every world is a function of its seed only.

Ray 2.60 binds its gRPC services to the wildcard address even for a node on 127.0.0.1, so a
cluster this map starts listens on every interface (docs/GUIDE.md, "Sweeps and clusters").
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from lpac_physics.errors import MissingPackageError

T = TypeVar("T")
R = TypeVar("R")

# Ray retries a task whose worker process died (killed, out of memory) this many times.
TASK_RETRIES = 3
ANSWER_TIMEOUT_S = 3.0
_SINGLE_THREADED = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def check_address(address: str, timeout_s: float = ANSWER_TIMEOUT_S) -> None:
    """Raises a ValueError that says what to do unless ``address`` (HOST:PORT, a Ray head's GCS
    port) accepts a TCP connection within ``timeout_s``."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--ray-address {address!r} is not HOST:PORT (e.g. 127.0.0.1:6379)")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            pass
    except OSError as err:
        reason = err.strerror or type(err).__name__
        raise ValueError(
            f"--ray-address {address} does not answer ({reason}); start the cluster there "
            "with `ray start --head --port PORT`, or leave --ray-address out to run one on "
            "this machine"
        ) from None


def _ray() -> Any:
    try:
        import ray
    except ImportError:
        raise MissingPackageError(
            "--executor ray needs Ray; install it with `pip install -e \".[cluster]\"`"
        ) from None
    return ray


def _single_threaded_call(fn: Callable[[T], R], task: T) -> R:
    """``fn(task)`` with PyTorch on one thread, as ``ProcessMap``'s workers run it."""
    import torch

    torch.set_num_threads(1)
    return fn(task)


class RayMap:
    """Tasks as Ray tasks of one CPU each, at most ``2 x in_flight`` submitted at a time (so
    an interrupt loses little work); yields ``(index, result)`` as they complete.

    Args:
      address: HOST:PORT of a running cluster; None starts one on this machine.
      workers: CPUs of the local cluster (None: all); on a joined cluster, how many tasks to
        keep in flight (None: the cluster's CPUs).
    """

    def __init__(self, address: str | None = None, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        if address is not None:
            check_address(address)
        _ray()  # a missing package fails here, before anything runs
        self.address = address
        self.workers = workers

    def __repr__(self) -> str:
        return f"RayMap(address={self.address!r}, workers={self.workers})"

    def _connect(self) -> Any:
        ray = _ray()
        if not ray.is_initialized():
            env = {"env_vars": _SINGLE_THREADED}
            if self.address is None:
                ray.init(num_cpus=self.workers or os.cpu_count() or 1, include_dashboard=False,
                         _node_ip_address="127.0.0.1", runtime_env=env, log_to_driver=False,
                         configure_logging=False)  # fmt: skip
            else:
                try:
                    ray.init(address=self.address, runtime_env=env, log_to_driver=False,
                             configure_logging=False)  # fmt: skip
                except ray.exceptions.AuthenticationError:
                    raise ConnectionError(
                        f"the Ray cluster at {self.address} asks for its token: export "
                        "RAY_AUTH_MODE=token with the token in ~/.ray/auth_token or "
                        "RAY_AUTH_TOKEN (`ray get-auth-token`), or start the cluster with "
                        "RAY_AUTH_MODE=disabled"
                    ) from None
        return ray

    def __call__(self, fn: Callable[[T], R], tasks: Sequence[T]) -> Iterator[tuple[int, R]]:
        if not tasks:
            return
        ray = self._connect()
        remote = ray.remote(num_cpus=1, max_retries=TASK_RETRIES)(_single_threaded_call)
        in_flight = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        fn_ref = ray.put(fn)
        pending: dict[Any, int] = {}
        queue = iter(enumerate(tasks))
        try:
            while True:
                while len(pending) < 2 * in_flight:
                    try:
                        i, task = next(queue)
                    except StopIteration:
                        break
                    pending[remote.remote(fn_ref, task)] = i
                if not pending:
                    return
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    yield pending.pop(ref), ray.get(ref)
        finally:
            for ref in pending:  # interrupted or failed: stop what is still queued
                ray.cancel(ref, force=True)

    def close(self) -> None:
        """Disconnects (and stops the cluster this map started)."""
        ray = _ray()
        if ray.is_initialized():
            ray.shutdown()
