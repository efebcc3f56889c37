"""Where a sweep's jobs run: local processes (the default) or a Ray cluster.

An executor takes a module-level function and a list of argument tuples and
yields ``(index, outcome)`` as each job finishes, in any order; ``outcome`` is the
function's return value, or the exception that the job died of (a worker that
crashed, a lost node), so the sweep can record it and go on. Jobs are seeded by
their arguments, so where they run never changes what they return.

- :class:`LocalExecutor`: in this process (``workers=1``) or in that many local
  processes (:class:`concurrent.futures.ProcessPoolExecutor`).
- :class:`RayExecutor`: one Ray task per job (``pip install 'multiscope[ray]'``).
  ``address=None`` starts a private Ray instance on this machine and stops it
  afterwards; ``"auto"`` joins the cluster this machine is part of (``ray start``);
  ``"ray://HOST:10001"`` connects through the Ray Client to a remote head node.
  Every node needs the same multiscope (and Python) installed; see docs/results/README.md.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from multiscope.errors import ConfigError

EXECUTORS = ("local", "ray")


class LocalExecutor:
    """Jobs in this process (``workers <= 1``) or in ``workers`` local processes."""

    name = "local"

    def __init__(self, workers: int = 1):
        self.workers = int(workers)

    def describe(self) -> str:
        return "this process" if self.workers <= 1 else f"{self.workers} local processes"

    def run(self, fn: Callable, jobs: Sequence[tuple]) -> Iterator[tuple[int, object]]:
        if self.workers <= 1:
            for i, args in enumerate(jobs):
                try:
                    outcome = fn(*args)
                except Exception as exc:  # noqa: BLE001 - the job's own failure, recorded by the caller
                    outcome = exc
                yield i, outcome
            return
        pool = ProcessPoolExecutor(max_workers=self.workers)
        try:
            pending = {pool.submit(fn, *args): i for i, args in enumerate(jobs)}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    i = pending.pop(future)
                    exc = future.exception()
                    yield i, exc if exc is not None else future.result()
        finally:
            # Stopped early (an error, Ctrl-C): drop the jobs not started rather than run them all first.
            pool.shutdown(wait=True, cancel_futures=True)


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ConfigError("--executor ray needs Ray: pip install 'multiscope[ray]'") from None
    return ray


class RayExecutor:
    """One Ray task per job, on a private local instance (``address=None``) or a cluster.

    Args:
        address: None (start Ray here and stop it after), ``"auto"`` (the running cluster this
            machine belongs to) or ``"ray://HOST:PORT"`` (Ray Client).
        task_cpus: CPUs each job asks for (a trial uses about one).
        init_options: further ``ray.init`` keywords (``runtime_env``, ``num_cpus`` of a local instance...),
            used when this executor starts or joins Ray.
    """

    name = "ray"

    def __init__(self, address: str | None = None, task_cpus: float = 1.0, **init_options):
        self.address = address
        self.task_cpus = task_cpus
        self.init_options = init_options

    def describe(self) -> str:
        return f"Ray ({self.address})" if self.address else "Ray (a local instance)"

    def run(self, fn: Callable, jobs: Sequence[tuple]) -> Iterator[tuple[int, object]]:
        ray = _import_ray()
        started_here = not ray.is_initialized()
        if started_here:
            try:
                ray.init(address=self.address, include_dashboard=False, log_to_driver=False, **self.init_options)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise ConfigError(f"--address {self.address}: cannot connect to Ray ({' '.join(str(exc).split())})") \
                    from None
        remote = ray.remote(num_cpus=self.task_cpus, max_retries=0)(fn)
        pending = {remote.remote(*args): i for i, args in enumerate(jobs)}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    i = pending.pop(ref)
                    try:
                        outcome = ray.get(ref)
                    except Exception as exc:  # noqa: BLE001 - a task that died (worker crash, lost node)
                        outcome = exc
                    yield i, outcome
        finally:
            for ref in pending:
                ray.cancel(ref)
            if started_here:
                ray.shutdown()


def make_executor(kind: str, workers: int = 1, address: str | None = None) -> LocalExecutor | RayExecutor:
    """``"local"`` (with ``workers``) or ``"ray"`` (with ``address``).

    Raises:
        ConfigError: an unknown kind, ``--address`` without Ray, or Ray not installed.
    """
    if kind == "local":
        if address:
            raise ConfigError("--address is for --executor ray")
        return LocalExecutor(workers)
    if kind == "ray":
        _import_ray()
        return RayExecutor(address)
    raise ConfigError(f"--executor {kind!r}: expected one of {', '.join(EXECUTORS)}")
