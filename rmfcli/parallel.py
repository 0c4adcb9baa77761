"""Independent tasks — evaluation episodes, training runs — on worker processes or a Ray cluster.

``run_tasks(fn, shared, items, ...)`` calls ``fn(shared, item)`` for every item and returns the
results in the items' order, whatever order they finished in, so that a report does not depend
on how it was computed. Three ways, one contract:

* in this process, one item after another (``workers=1`` without ``isolate``): what
  ``evaluate`` has always done, and the reference the others are tested against;
* local worker processes (``workers=N``, Python's ``multiprocessing``, started with ``spawn``:
  forking a process that has loaded torch, Open3D's TBB pool or PyBullet is not safe);
* Ray core tasks (``ray_address``: ``auto`` joins a running cluster or starts a local one, or
  ``HOST:PORT`` of a ``ray start --head``), each task one CPU unless asked for more.

Why local workers are not Ray: Ray's local mode runs tasks one at a time (it is a debugging aid),
and a local Ray cluster costs seconds of start-up and a few hundred MB of daemons on every
``evaluate``, for nothing a process per core does not give on one machine. Ray is imported only
on the ``ray_address`` path.

A task never vanishes from the results: one that raised, or whose worker died (killed, out of
memory, a crash in an extension), comes back as a ``Failure`` saying so, in its place, and the
other tasks still run.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import os
import signal
import socket
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from typing import Any, Generic, TypeVar

from rmfcli.errors import ConfigError

S = TypeVar("S")
T = TypeVar("T")
R = TypeVar("R")

# How long an explicit --ray HOST:PORT may take to accept a TCP connection before it is called
# unreachable (ray.init itself retries an unreachable address for minutes).
CONNECT_TIMEOUT_S = 10.0
RAY_AUTO = "auto"


@dataclass(frozen=True)
class Failure:
    """A task that gave no result: ``message`` says why (its exception, or how its worker
    process died)."""

    message: str


@dataclass(frozen=True)
class Done(Generic[R]):
    """What ``on_done`` is told after each task: its index in ``items`` and its outcome."""

    index: int
    outcome: R | Failure


def cpu_count() -> int:
    """The cores this process may use (its affinity mask, not the machine's total)."""
    with contextlib.suppress(AttributeError, OSError):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def _describe(err: BaseException) -> str:
    """One line for a task's exception: its type and the last line of its message."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return f"{type(err).__name__}: {lines[-1]}" if lines else type(err).__name__


def _call(fn: Callable[[S, T], R], shared: S, item: T) -> R | Failure:
    try:
        return fn(shared, item)
    except Exception as err:  # a task's failure is its own; the others go on
        return Failure(_describe(err))


def run_tasks(
    fn: Callable[[S, T], R],
    shared: S,
    items: Sequence[T],
    *,
    workers: int = 1,
    ray_address: str | None = None,
    isolate: bool = False,
    cpus_per_task: float = 1.0,
    on_done: Callable[[Done[R]], None] | None = None,
) -> list[R | Failure]:
    """``[fn(shared, item) for item in items]``, each a ``Failure`` where it gave no result.

    Args:
        fn: a module-level function (it is sent to the workers by reference: each worker must
            be able to import it — on a Ray cluster, every node needs rmfcli installed).
        shared: what every task reads (sent once to each worker process, or put once in Ray's
            object store).
        workers: local processes at once; with ``ray_address``, the most tasks in flight at
            once (0: as many as the cluster takes).
        ray_address: ``auto`` or ``HOST:PORT``: run on Ray (see ``connect_ray``).
        isolate: run in a worker process even when ``workers`` is 1 (a training run: a crash
            of one must not take the others down).
        cpus_per_task: CPUs Ray reserves for each task (a training run with subprocess
            environments needs more than one).
        on_done: called in this process after each task, in the order they finish.

    Raises:
        ConfigError: ``workers`` < 0, or < 1 without Ray; an unreachable Ray address.
    """
    if ray_address is not None:
        if workers < 0:
            raise ConfigError(f"--workers must be ≥ 1, got {workers}")
        return _run_ray(fn, shared, items, ray_address, workers, cpus_per_task, on_done)
    if workers < 1:
        raise ConfigError(f"--workers must be ≥ 1, got {workers}")
    if workers == 1 and not isolate:
        results: list[R | Failure] = []
        for i, item in enumerate(items):
            results.append(_call(fn, shared, item))
            if on_done is not None:
                on_done(Done(i, results[-1]))
        return results
    return _run_local(fn, shared, items, workers, on_done)


# -- local worker processes -------------------------------------------------------------------


def _worker_main(conn: Connection, fn: Callable[[Any, Any], Any], shared: Any) -> None:
    """A worker process: tasks in, outcomes out, until told to stop (None) or orphaned."""
    # Ctrl-C reaches the whole process group; the parent decides, and ends its workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if message is None:
            return
        index, item = message
        conn.send((index, _call(fn, shared, item)))


# A worker is one core's worth: the math libraries' own thread pools would only fight the
# other workers for the cores (Ray sets the same for a 1-CPU task). What a user set stays.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_thread_each() -> Iterator[None]:
    """The environment a spawned worker inherits, while it is started: one thread per pool."""
    unset = [name for name in THREAD_VARIABLES if name not in os.environ]
    for name in unset:
        os.environ[name] = "1"
    try:
        yield
    finally:
        for name in unset:
            del os.environ[name]


def _death(process: mp.process.BaseProcess) -> str:
    code = process.exitcode
    if code is not None and code < 0:
        with contextlib.suppress(ValueError):
            return f"killed by {signal.Signals(-code).name}"
    return f"exit code {code}"


@dataclass
class _Slot:
    process: mp.process.BaseProcess
    conn: Connection
    index: int | None = None  # the task it is running


def _run_local(
    fn: Callable[[S, T], R],
    shared: S,
    items: Sequence[T],
    workers: int,
    on_done: Callable[[Done[R]], None] | None,
) -> list[R | Failure]:
    ctx = mp.get_context("spawn")
    results: list[R | Failure | None] = [None] * len(items)
    pending = deque(range(len(items)))
    slots: list[_Slot] = []

    def finish(index: int, outcome: R | Failure) -> None:
        results[index] = outcome
        if on_done is not None:
            on_done(Done(index, outcome))

    def start() -> _Slot:
        parent, child = ctx.Pipe()
        # Not a daemon: a training run's environments are subprocesses of the worker.
        process = ctx.Process(target=_worker_main, args=(child, fn, shared), daemon=False)
        with _one_thread_each():
            process.start()
        child.close()
        slot = _Slot(process, parent)
        slots.append(slot)
        return slot

    def feed(slot: _Slot) -> None:
        if pending:
            slot.index = pending.popleft()
            slot.conn.send((slot.index, items[slot.index]))
        else:
            slot.index = None
            with contextlib.suppress(OSError):
                slot.conn.send(None)

    try:
        for _ in range(min(workers, len(items))):
            feed(start())
        while any(s.index is not None for s in slots):
            busy = [s for s in slots if s.index is not None]
            ready = wait([s.conn for s in busy] + [s.process.sentinel for s in busy])
            for slot in busy:
                if slot.index is None:
                    continue
                if slot.conn in ready or slot.conn.poll():
                    with contextlib.suppress(EOFError, OSError):
                        index, outcome = slot.conn.recv()
                        finish(index, outcome)
                        feed(slot)
                        continue
                if slot.process.sentinel in ready or not slot.process.is_alive():
                    slot.process.join()
                    finish(
                        slot.index,
                        Failure(
                            f"its worker process (pid {slot.process.pid}) died, "
                            f"{_death(slot.process)}"
                        ),
                    )
                    slot.index = None
                    slots.remove(slot)
                    if pending:
                        feed(start())
    finally:
        for slot in slots:
            if slot.process.is_alive() and slot.index is not None:
                slot.process.terminate()  # interrupted mid-task: stop it
        for slot in slots:
            slot.process.join(timeout=10)
            if slot.process.is_alive():
                slot.process.kill()
                slot.process.join()
            slot.conn.close()
    return [r if r is not None else Failure("never run") for r in results]


# -- Ray ------------------------------------------------------------------------------------


def check_ray_address(address: str) -> None:
    """``auto``, or a ``HOST:PORT`` that accepts a TCP connection within ``CONNECT_TIMEOUT_S``
    (``ray.init`` retries an unreachable address for minutes before it gives up); commands
    call it before any work.

    Raises:
        ConfigError: a malformed or unreachable address.
    """
    if address == RAY_AUTO:
        return
    host, sep, port = address.rpartition(":")
    if address.startswith("ray://"):
        raise ConfigError(
            f"--ray {address}: Ray Client addresses (ray://) are not supported; give the head "
            "node's HOST:PORT (6379 unless `ray start --head --port` said otherwise)"
        )
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--ray {address!r}: give auto or HOST:PORT, e.g. 10.0.0.5:6379")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as err:
        reason = "timed out" if isinstance(err, TimeoutError) else (err.strerror or str(err))
        raise ConfigError(
            f"--ray {address}: no Ray cluster reachable there ({reason}); start one with "
            "`ray start --head` on that machine, or use --ray auto"
        ) from None


@contextlib.contextmanager
def connect_ray(address: str, num_cpus: int | None = None) -> Iterator[Any]:
    """The ``ray`` module, connected for the duration of the block.

    ``auto``: an already initialised Ray (a test's ``ray.init``), else the cluster that
    ``ray start`` runs on this machine, else a new local one with ``num_cpus`` CPUs (default:
    every core), shut down at the end. ``HOST:PORT``: that cluster, checked first to be
    reachable. Ray only disconnects from a cluster it joined; it stops only one it started.

    Raises:
        ConfigError: the address is malformed or unreachable, or Ray refuses it.
    """
    check_ray_address(address)
    import ray

    if ray.is_initialized():
        yield ray
        return
    options: dict[str, Any] = {
        "logging_level": logging.WARNING,
        # Workers' stdout (pybullet's build-time banner) must not mix into this one's tables.
        "log_to_driver": False,
    }
    try:
        try:
            ray.init(address=address, **options)
        except ConnectionError:
            if address != RAY_AUTO:
                raise
            ray.init(num_cpus=num_cpus or cpu_count(), include_dashboard=False, **options)
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise ConfigError(f"--ray {address}: {_describe(err)}") from None
    try:
        yield ray
    finally:
        ray.shutdown()


def _run_ray(
    fn: Callable[[S, T], R],
    shared: S,
    items: Sequence[T],
    address: str,
    in_flight: int,
    cpus_per_task: float,
    on_done: Callable[[Done[R]], None] | None,
) -> list[R | Failure]:
    results: list[R | Failure | None] = [None] * len(items)
    with connect_ray(address, num_cpus=in_flight or None) as ray:
        # No retries: a task whose worker died is reported, not silently flown again.
        task = ray.remote(_call).options(num_cpus=cpus_per_task, max_retries=0)
        shared_ref = ray.put(shared)
        pending = deque(range(len(items)))
        running: dict[Any, int] = {}
        try:
            while pending or running:
                while pending and (not in_flight or len(running) < in_flight):
                    i = pending.popleft()
                    running[task.remote(fn, shared_ref, items[i])] = i
                done, _ = ray.wait(list(running), num_returns=1)
                for ref in done:
                    i = running.pop(ref)
                    try:
                        outcome = ray.get(ref)
                    except ray.exceptions.RayError as err:
                        outcome = Failure(f"its Ray task failed: {_describe(err)}")
                    results[i] = outcome
                    if on_done is not None:
                        on_done(Done(i, outcome))
        finally:
            for ref in running:  # interrupted: stop what is still flying
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
    return [r if r is not None else Failure("never run") for r in results]


__all__ = ["Done", "Failure", "check_ray_address", "connect_ray", "cpu_count", "run_tasks"]
