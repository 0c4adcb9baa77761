"""Statistical outlier removal (SOR, thesis §6.4.1, Eq. 6.1–6.3; SPEC §4).

For each point take the mean distance ``m_i`` to its k nearest neighbours; a point is an
outlier when ``m_i`` exceeds the global mean of the ``m_i`` plus ``n`` times their standard
deviation. Two counting conventions exist and both are offered:

``open3d`` (default, the library the thesis cites: ``remove_statistical_outlier``)
    The k neighbours include the point itself (distance 0), so ``m_i`` averages k − 1 real
    distances and a zero. Points whose ``m_i`` is 0 (k − 1 exact duplicates) are left out of
    the global sums but still counted in the divisor V (Open3D's own arithmetic):
    μ = Σ_{m>0} m / V, σ = sqrt(Σ_{m>0} (m − μ)² / (V − 1)), and a point is kept when
    0 < m_i < μ + n·σ, strictly.
``pcl``
    PCL's ``StatisticalOutlierRemoval``: k neighbours besides the point itself, μ and the
    sample σ over every point, kept when m_i ≤ μ + n·σ. On a cloud without duplicates this
    keeps the same points as ``open3d`` with k + 1 (every m_i scales by k/(k+1), the threshold
    with them) except for ties. ROS' ``pcl_ros`` node passes its ``mean_k`` on unchanged to an
    older PCL that counted the point itself, i.e. it behaves like ``pcl`` with k − 1.

Decision (a cloud too small for the statistic): a cloud with fewer points than one full
neighbourhood — k for ``open3d``, k + 1 for ``pcl`` — is passed through unfiltered (every point
kept, ``SorResult.filtered`` False). Open3D would silently average over fewer neighbours and,
below two points, keep nothing; for collision avoidance a sparse scan must not go blind.

Invalid points (NaN, ±inf, the (0, 0, 0) "no return" markers) are never neighbours: they are
dropped before filtering and reported as removed.

Backends compute the same thing: ``open3d`` (Open3D's own function, TBB-threaded) and
``scipy`` (a ``cKDTree`` query and the statistics below in numpy). ``auto`` is the faster on
this project's benchmark (docs/benchmarks.md).

The clouds of a whole recording (``filter``, a map, the replay's mask cache) go through
``sor_results`` / ``sor_masks``: on N worker processes, one thread (one core) each, handed out
in chunks and given back in the clouds' order; a window of chunks in flight bounds the memory
whatever the recording's length. Each cloud's SOR is the same function with the same inputs
wherever it runs, so the masks are identical, bit for bit, to one worker's.
"""

from __future__ import annotations

import contextlib
import math
import signal
import time
from collections import deque
from collections.abc import Generator, Iterable, Iterator
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from rmfcli.errors import ConfigError, RmfError
from rmfcli.outputs import interrupts_held

if TYPE_CHECKING:
    from multiprocessing.connection import Connection
    from multiprocessing.process import BaseProcess

Semantics = Literal["open3d", "pcl"]
Backend = Literal["auto", "open3d", "scipy"]
SEMANTICS: tuple[str, ...] = ("open3d", "pcl")
BACKENDS: tuple[str, ...] = ("auto", "open3d", "scipy")

# The faster backend on a 28,800-point puck-lite scan, k = 40 (rmfcli.bench_data).
DEFAULT_BACKEND: Literal["open3d", "scipy"] = "open3d"
# cKDTree query threads; -1 = every core, as Open3D's TBB does by default.
SCIPY_WORKERS = -1


@dataclass(frozen=True)
class SorParams:
    """SOR settings.

    Attributes:
        k: neighbours per point (``--sor-k``), ≥ 1 (≥ 2 for ``open3d``, whose k counts the
            point itself: with k = 1 every mean is 0 and every point would go).
        std_ratio: n of Eq. 6.3 (``--sor-n``), ≥ 0.
        semantics: ``open3d`` or ``pcl`` counting, see the module docstring.
        backend: ``auto``, ``open3d`` or ``scipy``.
    """

    k: int = 40
    std_ratio: float = 0.01
    semantics: str = "open3d"
    backend: str = "auto"

    def __post_init__(self) -> None:
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise ConfigError(f"--sor-k must be a whole number ≥ 1, got {self.k}")
        if self.semantics not in SEMANTICS:
            raise ConfigError(
                f"--sor-semantics must be one of {', '.join(SEMANTICS)}, got {self.semantics!r}"
            )
        if self.semantics == "open3d" and self.k < 2:
            raise ConfigError(
                "--sor-k 1 with open3d semantics counts only the point itself (every mean is 0 "
                "and every point would be removed): use --sor-k 2 or more, or --sor-semantics pcl"
            )
        if not (math.isfinite(self.std_ratio) and self.std_ratio >= 0):
            raise ConfigError(f"--sor-n must be a number ≥ 0, got {self.std_ratio}")
        if self.backend not in BACKENDS:
            raise ConfigError(
                f"SOR backend must be one of {', '.join(BACKENDS)}, got {self.backend!r}"
            )

    @property
    def neighbourhood(self) -> int:
        """Points in one neighbourhood, the query point included."""
        return self.k if self.semantics == "open3d" else self.k + 1

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class SorResult(NamedTuple):
    """Outcome of SOR on one cloud.

    Attributes:
        keep: (M,) bool over the input points (invalid ones False).
        valid: number of valid input points.
        kept: number of points kept.
        threshold: μ + n·σ, metres (NaN when not filtered).
        filtered: False when the cloud was too small and passed through.
    """

    keep: npt.NDArray[np.bool_]
    valid: int
    kept: int
    threshold: float
    filtered: bool


def valid_mask(points: npt.NDArray[np.floating[Any]]) -> npt.NDArray[np.bool_]:
    """(M,) True for points that are returns: finite and not (0, 0, 0)."""
    p = np.asarray(points)
    return np.asarray(np.isfinite(p).all(axis=1) & p.any(axis=1))


def mean_neighbour_distances(
    points: npt.NDArray[np.floating[Any]], params: SorParams, workers: int | None = None
) -> npt.NDArray[np.float64]:
    """(N,) m_i under ``params.semantics`` with a scipy cKDTree; needs N ≥ neighbourhood."""
    from scipy.spatial import cKDTree

    workers = SCIPY_WORKERS if workers is None else workers
    pts = np.asarray(points, dtype=np.float64)
    # Leaves of 32 and the sliding-midpoint tree were the fastest k = 40 queries measured
    # (scripts/scipy_sor_study.py); the result is exact whatever the tree.
    tree = cKDTree(pts, leafsize=32, balanced_tree=False, compact_nodes=False)
    # Querying in the tree's own order keeps consecutive queries in the same leaves (cache).
    order = tree.indices
    dist_sorted, _ = tree.query(pts[order], k=params.neighbourhood, workers=workers)
    dist = np.empty_like(np.asarray(dist_sorted).reshape(len(pts), -1))
    dist[order] = np.asarray(dist_sorted).reshape(len(pts), -1)
    if params.semantics == "open3d":
        return dist.mean(axis=1)
    # The nearest of the k + 1 is the point itself (or an exact duplicate: the same distance 0).
    return dist[:, 1:].mean(axis=1)


def threshold_and_keep(
    means: npt.NDArray[np.float64], std_ratio: float, semantics: str
) -> tuple[float, npt.NDArray[np.bool_]]:
    """Eq. 6.2–6.3 on the mean distances, with the rules of ``semantics``."""
    m = np.asarray(means, dtype=np.float64)
    v = m.size
    if semantics == "open3d":
        pos = m > 0
        mu = float(m[pos].sum()) / v
        sq = float(np.sum((m[pos] - mu) ** 2))
        sigma = math.sqrt(sq / (v - 1)) if v > 1 else math.nan
        thr = mu + std_ratio * sigma
        return thr, np.asarray((m > 0) & (m < thr))
    mu = float(m.mean())
    sigma = float(m.std(ddof=1)) if v > 1 else math.nan
    thr = mu + std_ratio * sigma
    return thr, np.asarray(m <= thr)


@contextlib.contextmanager
def _open3d_threads(o3d: Any, threads: int | None) -> Iterator[None]:
    """Open3D's TBB pool limited to ``threads`` inside (None: as it is). The limit is
    process-wide, so it is restored on the way out; an Open3D without ``set_max_threads``
    (before 0.20) keeps its default, every core."""
    limit = getattr(o3d.utility, "set_max_threads", None)
    if threads is None or limit is None:
        yield
        return
    before = o3d.utility.get_max_threads()
    limit(threads)
    try:
        yield
    finally:
        limit(before)


def _open3d_keep(
    points: npt.NDArray[np.float64], params: SorParams, threads: int | None = None
) -> npt.NDArray[np.bool_]:
    from rmfcli.quiet import quiet_import

    quiet_import("open3d")  # whole: a SIGTERM mid-import exits 1 (rmfcli.quiet)
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    with _open3d_threads(o3d, threads):
        _, idx = pc.remove_statistical_outlier(nb_neighbors=params.k, std_ratio=params.std_ratio)
    keep = np.zeros(len(points), dtype=bool)
    keep[np.asarray(idx, dtype=np.int64)] = True
    return keep


def resolve_backend(params: SorParams) -> str:
    """The backend that will run: ``auto`` → the default; Open3D cannot do n = 0 or ``pcl``."""
    backend = DEFAULT_BACKEND if params.backend == "auto" else params.backend
    if backend == "open3d" and (params.semantics != "open3d" or params.std_ratio == 0):
        # Open3D refuses std_ratio 0 and knows only its own counting; the numpy statistics
        # are the same definition.
        return "scipy"
    return backend


def statistical_outlier_removal(
    points: npt.NDArray[np.floating[Any]],
    params: SorParams | None = None,
    *,
    threads: int | None = None,
) -> SorResult:
    """SOR on one cloud.

    Args:
        points: (M, 3) metres, any frame; invalid rows are allowed and never kept.
        params: settings; defaults to the thesis' k = 40, n = 0.01, Open3D counting.
        threads: the most threads it may use (None: every core); the result is the same.

    Returns:
        ``SorResult`` with a keep mask over all M input rows.
    """
    params = params or SorParams()
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {pts.shape}")
    valid = valid_mask(pts)
    idx = np.flatnonzero(valid)
    keep = np.zeros(len(pts), dtype=bool)
    if idx.size < params.neighbourhood:
        keep[idx] = True
        return SorResult(keep, int(idx.size), int(idx.size), math.nan, False)
    vp = np.ascontiguousarray(pts[idx], dtype=np.float64)
    thr = math.nan
    if resolve_backend(params) == "open3d":
        sub = _open3d_keep(vp, params, threads)
    else:
        means = mean_neighbour_distances(vp, params, threads)
        thr, sub = threshold_and_keep(means, params.std_ratio, params.semantics)
    keep[idx[sub]] = True
    return SorResult(keep, int(idx.size), int(sub.sum()), thr, True)


# -- every cloud of a recording ----------------------------------------------------------------

# Clouds go to the workers in chunks of at least this many points (one cloud at the least): a
# 28,800-point scan is ≈ 0.1 s of SOR on one core, so a chunk's pickling and round trip (≈ 1 ms)
# are a small share of it, and chunks stay small enough that the last ones keep every worker busy.
CHUNK_POINTS = 50_000
# Chunks read and not yet given back, per worker: the bound on memory (a chunk's clouds, and
# the caller's records of them) whatever the recording's length, and the slack that lets a
# worker run ahead of a slower one.
WINDOW_PER_WORKER = 3


class ScanSor(NamedTuple):
    """One cloud's SOR in a stream.

    Attributes:
        result: what ``statistical_outlier_removal`` gives for it.
        seconds: the wall time of that SOR on its worker (one core).
    """

    result: SorResult
    seconds: float


def resolve_workers(workers: int | None) -> int:
    """``workers``, or for None every core this process may use.

    Raises:
        ConfigError: not a whole number ≥ 1.
    """
    if workers is None:
        from rmfcli.parallel import cpu_count

        return cpu_count()
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ConfigError(f"--workers must be a whole number ≥ 1, got {workers}")
    return int(workers)


def _timed(points: npt.NDArray[np.floating[Any]], params: SorParams) -> ScanSor:
    t0 = time.perf_counter()
    result = statistical_outlier_removal(points, params, threads=1)
    return ScanSor(result, time.perf_counter() - t0)


# A chunk's outcome: the results of its clouds up to the first that raised, and what it raised.
_Outcome = tuple[list[ScanSor], Exception | None]


def _filter_chunk(clouds: list[npt.NDArray[Any]], params: SorParams) -> _Outcome:
    done: list[ScanSor] = []
    try:
        for points in clouds:
            done.append(_timed(points, params))
    except Exception as err:  # raised in the cloud's place, after the ones before it
        return done, err
    return done, None


def sor_results(
    clouds: Iterable[npt.NDArray[np.floating[Any]]],
    params: SorParams | None = None,
    workers: int | None = None,
) -> Generator[ScanSor, None, None]:
    """SOR of every cloud of a stream, given back in the stream's order, on ``workers`` cores.

    Args:
        clouds: (M_i, 3) arrays as ``statistical_outlier_removal`` takes them, read only as the
            workers need them: at most ``WINDOW_PER_WORKER`` chunks a worker ahead of the
            results given back.
        params: the settings of every cloud.
        workers: worker processes, one thread (one core) each; None: every core this process
            may use. 1 filters in this process, on one thread. A stream of one chunk in all
            is filtered in this process whatever ``workers`` says: a worker's start-up (a
            fresh interpreter importing numpy and Open3D, about a second) would cost more.

    Yields:
        A ``ScanSor`` a cloud, in order; the same results, bit for bit, whatever ``workers``.

    Raises:
        ConfigError: ``workers`` < 1 (at once, before any cloud is read).
        RmfError: a worker process died (killed, out of memory).
        Whatever reading ``clouds`` or a cloud's SOR raised, in its place: after the results
        of the clouds before it.

    Ctrl-C reaches the worker processes too, and they ignore it: it interrupts this process,
    and the interrupt, or closing the generator (``contextlib.closing``; a caller that stops
    early should), ends them.
    """
    params = params or SorParams()
    n = resolve_workers(workers)
    if n == 1:
        return (_timed(points, params) for points in clouds)
    return _SorPool(_chunks(clouds, CHUNK_POINTS), params, n).results()


def sor_masks(
    clouds: Iterable[npt.NDArray[np.floating[Any]]],
    params: SorParams | None = None,
    workers: int | None = None,
) -> Generator[npt.NDArray[np.bool_], None, None]:
    """The keep masks of ``sor_results``: (M_i,) bool a cloud, in the clouds' order."""
    return _keeps(sor_results(clouds, params, workers))


def _keeps(results: Generator[ScanSor, None, None]) -> Generator[npt.NDArray[np.bool_], None, None]:
    with contextlib.closing(results):
        for scan in results:
            yield scan.result.keep


def _chunks(
    clouds: Iterable[npt.NDArray[np.floating[Any]]], points: int
) -> Iterator[list[npt.NDArray[Any]]]:
    """Consecutive clouds grouped into lists of at least ``points`` points (the last: what is
    left). Where reading fails, the clouds read before it still come out as a chunk first."""
    chunk: list[npt.NDArray[Any]] = []
    size = 0
    try:
        for cloud in clouds:
            chunk.append(np.asarray(cloud))
            size += len(chunk[-1])
            if size >= points:
                yield chunk
                chunk, size = [], 0
    except Exception:
        if chunk:
            yield chunk
        raise
    if chunk:
        yield chunk


# Held back while a worker process starts (``rmfcli.outputs.interrupts_held``).
_INTERRUPTS = {signal.SIGINT, signal.SIGTERM}


def _sor_worker(conn: Connection, params: SorParams) -> None:
    """A worker process: chunks of clouds in, their ``_Outcome`` out, until told to stop (None)
    or orphaned (the parent gone: its end of the pipe closed)."""
    # Ctrl-C reaches the whole process group; the parent decides, and ends its workers.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        # SIGTERM (the parent's terminate()) ends it at once from here on, without a word.
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _INTERRUPTS)
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if message is None:
            return
        seq, clouds = message
        done, error = _filter_chunk(clouds, params)
        try:
            conn.send((seq, (done, error)))
        except (EOFError, OSError):
            return
        except Exception as err:  # an exception that cannot be pickled: its message then
            error = RuntimeError(f"{type(error).__name__}: {error} ({err})")
            conn.send((seq, (done, error)))


class _Worker:
    """A worker process, this end of its pipe, and the chunk it is filtering (None: idle)."""

    def __init__(self, process: BaseProcess, conn: Connection) -> None:
        self.process = process
        self.conn = conn
        self.seq: int | None = None


class _SorPool:
    """``sor_results`` on worker processes: chunks are read ahead within a window, handed to
    idle workers (one chunk each at a time: neither end of a pipe ever waits on a send while
    the other does) and given back in order."""

    def __init__(
        self, chunks: Iterator[list[npt.NDArray[Any]]], params: SorParams, workers: int
    ) -> None:
        self.chunks = chunks
        self.params = params
        self.workers = workers
        self.window = WINDOW_PER_WORKER * workers
        self.slots: list[_Worker] = []
        self.waiting: deque[tuple[int, list[npt.NDArray[Any]]]] = deque()
        # Finished chunks not yet given back.
        self.done: dict[int, _Outcome] = {}
        self.read = 0  # chunks read (the next one's number)
        self.head = 0  # the chunk given back next
        self.exhausted = False

    def results(self) -> Generator[ScanSor, None, None]:
        try:
            while True:
                self._step(block=False)
                if self.head in self.done:
                    done, error = self.done.pop(self.head)
                    for scan in done:
                        yield scan
                        self._step(block=False)  # the workers kept busy while the caller works
                    if error is not None:
                        raise error
                    self.head += 1
                elif self.exhausted and self.head == self.read:
                    break
                else:
                    self._step(block=True)
            self._stop()
        finally:
            self._end()

    def _step(self, block: bool) -> None:
        self._read_ahead()
        self._feed()
        self._collect(block)

    def _read_ahead(self) -> None:
        while not self.exhausted and self.read - self.head < self.window:
            try:
                chunk = next(self.chunks)
            except StopIteration:
                self.exhausted = True
            except Exception as err:  # raised in its place, after the clouds before it
                self.done[self.read] = ([], err)
                self.read += 1
                self.exhausted = True
            else:
                self.waiting.append((self.read, chunk))
                self.read += 1

    def _feed(self) -> None:
        if not self.waiting:
            return
        if not self.slots and self.exhausted and len(self.waiting) == 1:
            # The whole stream is one chunk: filtered here, no worker started.
            seq, chunk = self.waiting.popleft()
            self.done[seq] = _filter_chunk(chunk, self.params)
            return
        idle = [w for w in self.slots if w.seq is None]
        more = min(len(self.waiting) - len(idle), self.workers - len(self.slots))
        # All started before any is sent to: a send waits until its worker has started.
        idle += [self._start() for _ in range(max(0, more))]
        for worker in idle:
            if not self.waiting:
                break
            worker.seq, chunk = self.waiting.popleft()
            with contextlib.suppress(OSError):  # a dead worker: _collect says so
                worker.conn.send((worker.seq, chunk))

    def _start(self) -> _Worker:
        import multiprocessing as mp
        from multiprocessing import resource_tracker

        from rmfcli.parallel import _one_thread_each

        # spawn, not fork: forking a process that has loaded Open3D's TBB pool is not safe.
        ctx = mp.get_context("spawn")
        if hasattr(signal, "pthread_sigmask"):
            # The first spawn starts multiprocessing's resource tracker, and starting it
            # unblocks SIGINT (rather than restoring the mask): it is started before the block.
            resource_tracker.ensure_running()
        parent, child = ctx.Pipe()
        process = ctx.Process(
            target=_sor_worker, args=(child, self.params), daemon=True, name="rmfcli-sor"
        )
        with _one_thread_each(), interrupts_held():
            process.start()
            # Recorded before the block ends, where a Ctrl-C held back meanwhile is raised.
            self.slots.append(_Worker(process, parent))
        child.close()
        return self.slots[-1]

    def _collect(self, block: bool) -> None:
        from multiprocessing.connection import wait

        busy = [w for w in self.slots if w.seq is not None]
        if not busy:
            if block:  # nothing to wait for: a bug, not a hang
                raise RuntimeError("internal: the SOR stream waits on no worker")
            return
        ready = wait(
            [w.conn for w in busy] + [w.process.sentinel for w in busy], None if block else 0
        )
        for worker in busy:
            assert worker.seq is not None
            if worker.conn in ready:
                try:
                    seq, out = worker.conn.recv()
                except (EOFError, OSError):
                    pass  # it died: below
                else:
                    self.done[seq] = out
                    worker.seq = None
                    continue
            if worker.conn in ready or worker.process.sentinel in ready:
                self.done[worker.seq] = ([], self._died(worker))

    def _died(self, worker: _Worker) -> RmfError:
        from rmfcli.parallel import _death

        worker.process.join(timeout=5)
        self.slots.remove(worker)
        worker.conn.close()
        return RmfError(
            f"a SOR worker process (pid {worker.process.pid}) died, {_death(worker.process)}: "
            "out of memory? Fewer --workers need less"
        )

    def _stop(self) -> None:
        """The end of the stream: every worker told to stop, and waited for."""
        for worker in self.slots:
            with contextlib.suppress(OSError):
                worker.conn.send(None)
        for worker in self.slots:
            worker.process.join(timeout=5)

    def _end(self) -> None:
        """Whatever ended the stream (its end, an error, Ctrl-C, the caller closing it): no
        worker outlives it. SIGTERM ends a worker without a word (it has no handler)."""
        for worker in self.slots:
            if worker.process.is_alive():
                worker.process.terminate()
        for worker in self.slots:
            worker.process.join(timeout=5)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join()
            worker.conn.close()
        self.slots.clear()
