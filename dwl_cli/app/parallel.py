"""Spread independent chunks of work over local processes or a Dask cluster (docs/design.md).

:func:`run_chunks` splits the items (run indices, repeats or seeds) into contiguous chunks, calls
``fn(*args, chunk)`` once per chunk (``fn``: a top-level, picklable function) and returns the results in
chunk order: in this process (``workers=1``), over fresh ``spawn`` processes (``workers=N``) or on a Dask
``scheduler`` (the ``dask`` extra).  A run's numbers depend on (seed, namespace, run index) only, so the
result is the serial one whatever the chunking.  On Dask, a process keeps one session per scheduler, its
arguments sent to every worker once (not once per chunk or per call on the same points), and splits the items
into several chunks per worker thread, so that a thread done early steals from a slow one.  ``progress`` is reported in units of the items' weights:
the chunk running here as it goes (``fn(..., progress=)``), a chunk elsewhere when it has finished.
"""

from __future__ import annotations

import atexit
import dataclasses
import itertools
import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Sequence, TypeVar

from dwl_cli import cancel, install_extra
from dwl_cli.core.progress import Progress
from dwl_cli.errors import DwlError, InputError, WorkError

T = TypeVar("T")
CONNECT_TIMEOUT = "5s"  # how long to try to reach a scheduler
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
_POLL = 0.1  # seconds between two looks for a Ctrl-C while waiting for workers


def check_workers(workers: int) -> int:
    """Refuse a worker count below 1."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"--workers: expected a whole number of processes, at least 1, got {workers}.")
    return workers


def split(items: Sequence[T], parts: int, weights: Sequence[float] | None = None) -> list[list[T]]:
    """``items`` as at most ``parts`` contiguous, non-empty chunks of near-equal size (or total ``weights``)."""
    items = list(items)
    parts = max(1, min(parts, len(items)))
    if weights is not None:
        cum = [0.0]
        for w in weights:
            cum.append(cum[-1] + float(w))
        bounds = [0]
        for k in range(1, parts):
            target = cum[-1] * k / parts
            i = min(range(bounds[-1] + 1, len(items)), key=lambda j: abs(cum[j] - target), default=len(items))
            bounds.append(i)
        bounds.append(len(items))
        return [items[a:b] for a, b in zip(bounds, bounds[1:]) if b > a]
    size, extra = divmod(len(items), parts)
    out, start = [], 0
    for k in range(parts):
        end = start + size + (1 if k < extra else 0)
        out.append(items[start:end])
        start = end
    return [c for c in out if c]


def run_chunks(fn: Callable[..., Any], items: Sequence[Any], workers: int = 1, scheduler: str | None = None,
               args: tuple = (), helpers: Helpers | None = None, weights: Sequence[float] | None = None,
               progress: Progress | None = None) -> list[Any]:
    """``[fn(*args, chunk) for chunk in split(items, ...)]`` on the chosen executor (module docstring); with
    ``helpers`` instead of ``workers``, one chunk here and one on each helper if :meth:`Helpers.pays`."""
    check_workers(workers)
    items = list(items)
    if not items:
        return []
    if scheduler is not None:
        return _on_dask(fn, items, workers, scheduler, args, weights, progress)
    if helpers is not None and helpers.pays():
        return helpers.run(fn, items, args, weights, progress)
    if workers == 1 or helpers is not None:
        return [_here(fn, args, items, progress)]
    chunks = split(items, workers, weights)
    tally = _Tally(chunks, weights, progress)
    try:
        with ProcessPoolExecutor(max_workers=len(chunks), mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_worker_start) as pool:
            return _results(tally.watch([pool.submit(_call, fn, args, c) for c in chunks]), tally)
    except BrokenProcessPool:
        raise _died(workers) from None


def _here(fn: Callable[..., Any], args: tuple, chunk: list, progress: Progress | None) -> Any:
    return fn(*args, chunk) if progress is None else fn(*args, chunk, progress=progress)


class _Tally:
    """The progress of chunks of work, in units of their items' weights."""

    def __init__(self, chunks: list[list], weights: Sequence[float] | None, progress: Progress | None):
        ends = list(itertools.accumulate(len(c) for c in chunks))  # the chunks are contiguous (split)
        per_item = [1.0] * ends[-1] if weights is None else [float(w) for w in weights]
        self._sizes = [sum(per_item[e - len(c) : e]) for c, e in zip(chunks, ends)]
        self._total = sum(self._sizes)
        self._progress = progress
        self._futures: list[tuple[int, Any]] = []
        self._mine = 0.0  # units done by the chunk running here

    def watch(self, futures: list, first: int = 0) -> list:
        self._futures = [(first + k, f) for k, f in enumerate(futures)]
        return futures

    def here(self, k: int) -> Progress | None:
        if self._progress is None:
            return None

        def mine(done: float, total: float) -> None:
            self._mine = self._sizes[k] * (min(done / total, 1.0) if total > 0 else 1.0)
            self.report()

        return mine

    def report(self) -> None:
        if self._progress is not None:
            self._progress(self._mine + sum(self._sizes[k] for k, f in self._futures if f.done()), self._total)


def _died(workers: int) -> WorkError:
    return WorkError(f"--workers {workers}: a worker process died (out of memory or killed?); "
                     "nothing was written. Retry with fewer --workers.")


SPARE = 0.5  # of one core, that other programs may use with this process and its helpers still having a core each


class CpuMeter:
    """The cores the machine's other programs have used since the meter was made (``/proc/stat``; Linux)."""

    def __init__(self, sample: Callable[[], tuple[float | None, float, float]] | None = None) -> None:
        self._sample = sample or _sample  # (machine busy s, this process's CPU s, a clock's s)
        self._start = self._sample()

    def others(self, helpers_cpu: float = 0.0) -> float | None:
        """Cores used by other programs (``helpers_cpu``: the helpers' CPU seconds); None where unmeasurable."""
        busy, own, t = self._sample()
        if busy is None or self._start[0] is None or t <= self._start[2]:
            return None
        return max(0.0, (busy - self._start[0]) - (own - self._start[1]) - helpers_cpu) / (t - self._start[2])

    def spare(self, processes: int, helpers_cpu: float = 0.0) -> bool:
        """Whether the machine has had a core for each of ``processes``; True where it cannot tell."""
        others = self.others(helpers_cpu)
        return others is None or others <= (os.cpu_count() or 1) - processes + SPARE


def _sample() -> tuple[float | None, float, float]:
    return _busy_seconds(), time.process_time(), time.monotonic()


def _busy_seconds() -> float | None:
    try:
        with open("/proc/stat", "rb") as f:
            fields = f.readline().split()
        if fields[0] != b"cpu":
            return None
        t = [float(x) for x in fields[1:9]]  # user nice system idle iowait irq softirq steal (guest is in user)
        return (sum(t) - t[3] - t[4]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


class Helpers:
    """``count`` local worker processes (``spawn``) started ahead of the work they will share, each running
    ``warm`` meanwhile; a context manager (leaving it stops them)."""

    def __init__(self, count: int, warm: tuple[Callable[..., Any], tuple] | None = None):
        self.count = count
        self._meter = CpuMeter()
        self._pool = ProcessPoolExecutor(max_workers=count, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_worker_start)
        fn, args = warm or (_nothing, ())
        self._warm = [self._pool.submit(_warm, fn, args) for _ in range(count)]  # each: its CPU seconds

    def __enter__(self) -> Helpers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def ready(self) -> bool:
        return all(f.done() and not f.cancelled() and f.exception() is None for f in self._warm)

    def pays(self) -> bool:
        """Whether sharing work now pays: every helper is ready and the machine has had a core for each process."""
        return self.ready() and self._meter.spare(self.count + 1, sum(f.result() for f in self._warm))

    def run(self, fn: Callable[..., Any], items: list, args: tuple = (),
            weights: Sequence[float] | None = None, progress: Progress | None = None) -> list[Any]:
        """``fn(*args, chunk)`` of ``count + 1`` chunks of ``items``: the first here, the others on the helpers."""
        chunks = split(items, self.count + 1, weights)
        tally = _Tally(chunks, weights, progress)
        try:
            futures = tally.watch([self._pool.submit(_call, fn, args, c) for c in chunks[1:]], first=1)
            try:
                mine = _here(fn, args, chunks[0], tally.here(0))
            except BaseException:
                _stop(futures)
                raise
            return [mine, *_results(futures, tally)]
        except BrokenProcessPool:
            raise _died(self.count + 1) from None

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _nothing() -> None:
    return None


def _warm(fn: Callable[..., Any], args: tuple) -> float:
    fn(*args)
    return time.process_time()


def _stop(futures: list) -> None:
    for f in futures:
        f.cancel()
    for child in multiprocessing.active_children():
        os.kill(child.pid, signal.SIGINT)


ORPHAN_POLL = 1.0  # seconds between a worker's looks at whether its parent is still there


def _worker_start() -> None:
    """Worker start-up: one BLAS/OpenMP thread, a cooperative Ctrl-C (:mod:`dwl_cli.cancel`), a watch on its parent."""
    for name in _THREAD_VARS:
        os.environ.setdefault(name, "1")
    cancel.install()
    parent = multiprocessing.parent_process()  # the process that spawned this one, even if it has gone already
    threading.Thread(target=_exit_with_parent, args=(parent.pid if parent else os.getppid(),), name="dwl-parent-watch",
                     daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    """End this worker once its parent has gone (a killed parent leaves a pool's processes behind); what it was
    writing is a transaction not yet committed."""
    while os.getppid() == parent:
        time.sleep(ORPHAN_POLL)
    os._exit(1)


def _results(futures: list, tally: _Tally) -> list[Any]:
    """The local workers' results in order; a Ctrl-C while waiting is passed on to the workers, then raised."""
    try:
        while wait(futures, timeout=_POLL, return_when=FIRST_EXCEPTION).not_done:
            cancel.check()
            tally.report()
        cancel.check()
        tally.report()
    except KeyboardInterrupt:
        _stop(futures)
        raise
    return [f.result() for f in futures]


def _call(fn: Callable[..., Any], args: tuple, chunk: list) -> Any:
    return fn(*args, chunk)


def check_scheduler(address: str) -> str:
    """Refuse a scheduler address that is not ``[scheme://]host:port``, or Dask not installed."""
    try:
        from distributed.comm import (  # lazy: optional, and slow at start-up time
            parse_address,
            parse_host_port,
        )
    except ImportError:
        raise InputError("--scheduler: needs Dask distributed, which is not installed; "
                         f"run `{install_extra('dask')}` or drop --scheduler.") from None
    try:
        scheme, loc = parse_address(address)
        if scheme in ("tcp", "tls", "ws", "wss"):
            parse_host_port(loc)
    except (ValueError, TypeError) as err:
        raise InputError(f"--scheduler: '{address}' is not a scheduler address ({err}); "
                         "expected e.g. tcp://host:8786.") from None
    return address


CHUNKS_PER_THREAD = 2
"""Chunks per Dask worker thread: enough that a thread done early steals another's, few enough that each chunk
still steps its runs together."""


def _layout(arg: Any) -> tuple[type, tuple[str, ...]] | None:
    """How an argument travels: a dataclass field by field (its class and field names), anything else whole (None)."""
    if dataclasses.is_dataclass(arg) and not isinstance(arg, type) and all(f.init for f in dataclasses.fields(arg)):
        return type(arg), tuple(f.name for f in dataclasses.fields(arg))
    return None


def _parts(arg: Any, layout: tuple[type, tuple[str, ...]] | None) -> list[Any]:
    return [arg] if layout is None else [getattr(arg, name) for name in layout[1]]


def _rebuilt(layout: tuple[type, tuple[str, ...]] | None, parts: list[Any]) -> Any:
    return parts[0] if layout is None else layout[0](**dict(zip(layout[1], parts)))


def _call_shared(fn: Callable[..., Any], layouts: list, parts: list[list[Any]], chunk: list) -> Any:
    """A chunk on a Dask worker: the arguments rebuilt from their parts (the futures already resolved)."""
    return fn(*(_rebuilt(lay, p) for lay, p in zip(layouts, parts)), chunk)


class _Session:
    """This process's connection to one Dask scheduler, and the arguments its workers hold (by dask token)."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self.shared: dict[str, Any] = {}  # dask token -> the future of a scattered value

    def share(self, args: tuple) -> tuple[list, list[list[Any]]]:
        """``args`` for :func:`_call_shared`: each argument's layout, and its parts as futures.

        A dataclass argument travels field by field, anything else whole.  A part is scattered to every worker
        (``broadcast``) unless the previous call of this session had an equal one (same dask token); the
        workers keep the latest call's parts, and only those.  So the store's points reach each worker once
        while the calls use the same points (another seed, other conditions, evaluating then relearning)."""
        from dask.base import tokenize  # lazy: optional, and slow at start-up time

        layouts = [_layout(a) for a in args]
        parts = [_parts(a, lay) for a, lay in zip(args, layouts)]
        tokens = [[tokenize(v) for v in p] for p in parts]
        values = {t: v for p, ts in zip(parts, tokens) for v, t in zip(p, ts)}
        held = {t: f for t, f in self.shared.items() if t in values and f.status == "finished"}
        missing = [t for t in values if t not in held]
        if missing:
            futures = self.client.scatter([values[t] for t in missing], broadcast=True, hash=False)
            held.update(zip(missing, futures))
        self.shared = held  # the parts of earlier calls are released
        return layouts, [[held[t] for t in ts] for ts in tokens]

    def forget(self) -> None:
        """Release what the workers hold for this session."""
        self.shared.clear()


_SESSIONS: dict[str, _Session] = {}


def _session(address: str) -> _Session:
    """The session with the scheduler at ``address``: made on first use, kept until :func:`close_sessions`
    (or the end of the process), made again if its connection was lost."""
    from distributed import Client  # lazy: optional, and slow at start-up time

    session = _SESSIONS.get(address)
    if session is not None and session.client.status == "running":
        return session
    if session is not None:
        _close(_SESSIONS.pop(address))
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError) as err:
        raise WorkError(f"--scheduler: cannot reach the Dask scheduler at {address} ({err}); "
                        "start it (`dask scheduler`) or check the address.") from None
    if not _SESSIONS:
        atexit.register(close_sessions)
    _SESSIONS[address] = _Session(client)
    return _SESSIONS[address]


def _close(session: _Session) -> None:
    session.forget()
    try:
        session.client.close(timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError):  # the scheduler has gone: nothing left to release
        pass


def close_sessions() -> None:
    """Close every Dask session of this process (the workers then drop the arguments they hold for it)."""
    while _SESSIONS:
        _close(_SESSIONS.popitem()[1])


def _on_dask(fn: Callable[..., Any], items: list, workers: int, address: str, args: tuple,
             weights: Sequence[float] | None = None, progress: Progress | None = None) -> list[Any]:
    check_scheduler(address)
    session = _session(address)
    client = session.client
    try:
        threads = sum(client.nthreads().values())
        if not threads:
            raise WorkError(f"--scheduler: the Dask scheduler at {address} has no workers; start some "
                            f"(`dask worker {address}`) and retry.")
        chunks = split(items, max(workers, CHUNKS_PER_THREAD * threads), weights)
        layouts, parts = session.share(args)
        n = len(chunks)
        futures = client.map(_call_shared, [fn] * n, [layouts] * n, [parts] * n, chunks, pure=False)
        tally = _Tally(chunks, weights, progress)
        tally.watch(futures)
        try:
            while not all(f.done() for f in futures):
                cancel.check()
                tally.report()
                time.sleep(_POLL)
            tally.report()
        except KeyboardInterrupt:
            client.cancel(futures)
            raise
        return client.gather(futures)
    except DwlError:
        raise
    except ImportError as err:
        raise WorkError(f"--scheduler: a Dask worker at {address} cannot import dwl ({err}); install the same "
                        "dwl version on every worker.") from None
    except (OSError, TimeoutError) as err:
        _close(_SESSIONS.pop(address, session))
        raise WorkError(f"--scheduler: lost the Dask scheduler at {address} ({err}); nothing was written. "
                        "Retry when it is back.") from None
