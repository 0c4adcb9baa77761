"""Independent tasks — evaluation episodes, training runs — on worker processes or a Ray cluster.

``run_tasks(fn, shared, items, ...)`` calls ``fn(shared, item)`` for every item and returns the
results in the items' order, whatever order they finished in, so that a report does not depend
on how it was computed. Three ways, one contract:

* in this process, one item after another (``workers=1`` without ``isolate``): what
  ``evaluate`` has always done, and the reference the others are tested against;
* local worker processes (``workers=N``, Python's ``multiprocessing``, started with ``spawn``:
  forking a process that has loaded torch, Open3D's TBB pool or PyBullet is not safe);
* Ray core tasks (``ray_address``: ``auto`` joins the cluster ``ray start`` runs here or starts
  a local one, or ``HOST:PORT`` of a ``ray start --head``), each task one CPU unless asked for
  more.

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
import sys
import tempfile
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any, Generic, TypeVar

from rmfcli.errors import ConfigError

S = TypeVar("S")
T = TypeVar("T")
R = TypeVar("R")

# How long an explicit --ray HOST:PORT may take to accept a TCP connection before it is called
# unreachable (ray.init itself retries an unreachable address for minutes).
CONNECT_TIMEOUT_S = 10.0
RAY_AUTO = "auto"
# How long an interrupted run waits for its cancelled Ray tasks to end.
CANCEL_WAIT_S = 10.0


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


# What a Ray driver would otherwise print into the user's terminal, or do to its signals: the
# C++ core's failure-signal handler (absl's, which takes SIGTERM too and prints a stack dump for
# it), the C++ core's informational lines (a new authentication token, gRPC reconnects).
RAY_QUIET = {"RAY_DISABLE_FAILURE_SIGNAL_HANDLER": "1"}


@contextlib.contextmanager
def _ray_keeps_off_signals() -> Iterator[None]:
    """While Ray starts: SIGTERM held back, and this program's SIGINT and SIGTERM handlers put
    back after.

    ``ray.init`` replaces the SIGTERM handler with its own (``sys.exit``) and its C++ core
    installs a failure handler over it: a SIGTERM then ended rmfcli with Ray's stack dump and
    exit 134, or 1, instead of one line and 143. And the daemons of a local cluster (GCS,
    raylet) start in this process group, so the SIGTERM that a job scheduler, ``timeout`` or a
    terminal sends to the whole group killed them at once, and the driver waited a minute for
    them before Ray aborted it. A blocked signal stays blocked in every process started while
    it is (daemons and, through the raylet, workers), so they let it pass, as Ray itself makes
    them let SIGINT pass; ``_shutdown`` stops them. A SIGTERM sent meanwhile is delivered when
    the block ends, to this program's own handler.
    """
    main = threading.current_thread() is threading.main_thread()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
    try:
        yield
    except SystemExit as err:
        # A thread started before the block took the SIGTERM, and Ray's handler ran for it
        # (``sys.exit(15)``): it goes to this program's handler instead.
        own = handlers.get(signal.SIGTERM)
        if err.code == signal.SIGTERM and callable(own):
            own(signal.SIGTERM, None)
        raise
    finally:
        for signum, handler in handlers.items():
            if handler is not None:
                signal.signal(signum, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


@contextlib.contextmanager
def _stderr_aside() -> Iterator[None]:
    """File descriptor 2 into a discarded file while Ray starts: its C++ core writes there, not
    through Python (the authentication token it made, the first time on a machine); what goes
    wrong is raised, and said in one line (``connect_ray``)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with tempfile.TemporaryFile() as aside:
            os.dup2(aside.fileno(), 2)
            try:
                yield
            finally:
                sys.stderr.flush()
                os.dup2(saved, 2)
    finally:
        os.close(saved)


@contextlib.contextmanager
def _interrupts_kept() -> Iterator[None]:
    """In the block, Ctrl-C and SIGTERM come out as the exceptions this program's handlers
    raise for them, not as Ray's: a wait in Ray's C++ core that a handler interrupts ends in a
    plain ``KeyboardInterrupt`` of Ray's own, so a SIGTERM (``rmfcli.cli``'s ``Terminated``) was
    reported as a Ctrl-C, exit 130 instead of 143. The handlers are wrapped to keep what they
    raise, and the first of it is raised again in place of Ray's."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    raised: list[BaseException] = []

    def keeping(handler: Callable[[int, Any], Any]) -> Callable[[int, Any], Any]:
        def on_signal(signum: int, frame: Any) -> Any:
            try:
                return handler(signum, frame)
            except BaseException as err:
                raised.append(err)
                raise

        return on_signal

    wrapped: dict[signal.Signals, Any] = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        handler = signal.getsignal(sig)
        if callable(handler):
            wrapped[sig] = (handler, keeping(handler))
            signal.signal(sig, wrapped[sig][1])
    try:
        yield
    except KeyboardInterrupt as err:
        if raised and err is not raised[0]:
            raise raised[0] from None
        raise
    finally:
        for sig, (handler, wrapper) in wrapped.items():
            # A handler that changed itself meanwhile (SIGTERM ignored after the first) stays.
            if signal.getsignal(sig) is wrapper:
                signal.signal(sig, handler)


def _started_cluster() -> str | None:
    """``--ray auto``'s cluster: ``RAY_ADDRESS`` where set (as for Ray itself), else the one
    that ``ray start`` runs on this machine if it answers; None: start a local one.

    Not Ray's own ``address="auto"``, which also joins any cluster it finds running here — the
    throwaway one of another program's ``ray.init()`` (a notebook, a test), whose end then
    kills this command's tasks ("NodeDiedError").
    """
    import ray._private.utils as ray_utils

    env = os.environ.get("RAY_ADDRESS", "").strip()
    if env:
        return env
    read = getattr(ray_utils, "read_ray_address", None)  # the file `ray start` writes
    address = read() if callable(read) else None
    if not address:
        return None
    host, _, port = str(address).rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=1.0):
            return str(address)
    except (OSError, ValueError):  # stopped since, without `ray stop`
        return None


def _descendants() -> dict[int, str]:
    """``{pid: start time}`` of every process below this one (Linux's /proc; none elsewhere)."""
    children: dict[int, list[tuple[int, str]]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:  # gone meanwhile
            continue
        rest = text[text.rindex(")") + 2 :].split()  # state, ppid, …; the 20th: start time
        children.setdefault(int(rest[1]), []).append((int(stat.parent.name), rest[19]))
    found: dict[int, str] = {}
    todo = [os.getpid()]
    while todo:
        for pid, start in children.get(todo.pop(), []):
            if pid not in found:
                found[pid] = start
                todo.append(pid)
    return found


def _kill_started(before: dict[int, str]) -> None:
    """SIGKILL to every process started below this one since ``before`` (a
    ``_descendants()``): each is stopped first, until no new one appears, so that none starts
    another, nor is orphaned out of reach, meanwhile."""
    stopped: dict[int, str] = {}
    while True:
        new = {p: t for p, t in _descendants().items() if before.get(p) != t and p not in stopped}
        if not new:
            break
        for pid, start in new.items():
            _kill_if(pid, start, signal.SIGSTOP)
        stopped.update(new)
    for pid, start in stopped.items():
        _kill_if(pid, start, signal.SIGKILL)


def _kill_if(pid: int, start: str, signum: int) -> None:
    """``signum`` to ``pid`` if it is still the process that started at ``start`` (not a new
    one on a reused pid)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
        if text[text.rindex(")") + 2 :].split()[19] == start:
            os.kill(pid, signum)
    except (OSError, ValueError, IndexError):  # gone meanwhile
        pass


def _shutdown(ray: Any, before: dict[int, str]) -> None:
    """``ray.shutdown()``, and every process Ray started here since ``before`` (a
    ``_descendants()``) gone with it.

    They let SIGTERM pass (``_ray_keeps_off_signals``), so Ray's second of grace for each kind
    of process (``Node.kill_all_processes(allow_graceful=True)``) would add seconds to every
    run: they are stopped at once. And the raylet's agents (dashboard, runtime environments),
    which it would have stopped on a SIGTERM, outlive a raylet stopped so: what is left is
    killed here.
    """
    started = {pid: t for pid, t in _descendants().items() if before.get(pid) != t}
    node = getattr(getattr(ray, "_private", None), "worker", None)
    node = getattr(node, "_global_node", None)
    kill = getattr(node, "kill_all_processes", None)
    if callable(kill):

        def at_once(*args: Any, **kwargs: Any) -> Any:
            return kill(*args, **{**kwargs, "allow_graceful": False})

        node.kill_all_processes = at_once  # type: ignore[union-attr]
    try:
        ray.shutdown()
    finally:
        # Orphaned by now, so no descendants any more: each is looked up by its pid.
        for pid, start in started.items():
            _kill_if(pid, start, signal.SIGKILL)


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
    for name, value in RAY_QUIET.items():
        os.environ.setdefault(name, value)  # read when ray is imported: before it
    import ray

    if ray.is_initialized():
        with _interrupts_kept():
            yield ray
        return
    before = _descendants()
    options: dict[str, Any] = {
        "logging_level": logging.WARNING,
        # Workers' stdout (pybullet's build-time banner) must not mix into this one's tables.
        "log_to_driver": False,
    }
    join = address if address != RAY_AUTO else _started_cluster()
    try:
        with _ray_keeps_off_signals(), _stderr_aside():
            if join is not None:
                ray.init(address=join, **options)
            else:
                ray.init(
                    address="local",  # a new one, whatever Ray finds running
                    num_cpus=num_cpus or cpu_count(),
                    include_dashboard=False,
                    **options,
                )
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise ConfigError(f"--ray {address}: {_describe(err)}") from None
    except BaseException:  # stopped while it started: what it started goes too, at once
        _kill_started(before)
        ray.shutdown()
        raise
    try:
        with _interrupts_kept():
            yield ray
    finally:
        _shutdown(ray, before)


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
            if running:  # interrupted: stop what is still flying, and wait until it has
                for ref in running:
                    with contextlib.suppress(Exception):
                        ray.cancel(ref, force=True)
                # so that no task writes on once the caller tidies up (a sweep's run folders)
                with contextlib.suppress(Exception):
                    ray.wait(list(running), num_returns=len(running), timeout=CANCEL_WAIT_S)
    return [r if r is not None else Failure("never run") for r in results]


__all__ = ["Done", "Failure", "check_ray_address", "connect_ray", "cpu_count", "run_tasks"]
