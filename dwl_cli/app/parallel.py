"""Spread independent chunks of work over local processes or a Dask cluster (DESIGN §7).

:func:`run_chunks` is the one way every command parallelises: it splits the
items (run indices, repeat indices or seeds) into contiguous chunks, calls
``fn(*args, chunk)`` once per chunk and returns the results in chunk order.

* ``workers=1`` and no scheduler: one chunk, run in this process (no pickling).
* ``workers=N``: up to N chunks over a :class:`~concurrent.futures.ProcessPoolExecutor`
  of fresh (``spawn``) processes, so nothing of the parent's threads or open
  files is inherited.
* ``scheduler=ADDRESS``: the chunks go to a running Dask distributed scheduler
  (the ``dask`` extra: ``pip install '.[dask]'`` from a clone), as many as the cluster has threads (or
  ``workers``, whichever is larger).  The cluster's workers must be able to
  import ``dwl_cli`` and, for ``reproduce``, to reach the output directory.

A run draws its numbers from (seed, namespace, run index) only, so the merged
result is bit-identical to the serial one whatever the executor or chunking.
``fn`` must be a top-level (picklable) function.

Given a ``progress`` callback (:mod:`dwl_cli.core.progress`), :func:`run_chunks` reports in units of the
items' weights (one each by default): the chunk running in this process as it reports itself (``fn`` is
then called with ``progress=``), a chunk running elsewhere whole when it has finished.
"""

from __future__ import annotations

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
    """``items`` as at most ``parts`` contiguous, non-empty chunks of near-equal size (or, given ``weights``, one
    per item, of near-equal total weight), in order."""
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
    """``[fn(*args, chunk) for chunk in chunks]``, the chunks of ``items`` (contiguous; of near-equal total
    ``weights`` if given, one per item) run on the chosen executor.

    With ``helpers`` (processes started ahead, :class:`Helpers`) instead of ``workers``: one chunk here and one
    on each helper if :meth:`Helpers.pays`, else all of it here.  ``progress``: see the module's docstring."""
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
    """``fn(*args, chunk)`` in this process, reporting to ``progress`` if there is one."""
    return fn(*args, chunk) if progress is None else fn(*args, chunk, progress=progress)


class _Tally:
    """The progress of chunks of work, in units of their items' weights: a chunk that runs elsewhere counts when
    its future is done (:meth:`report`, called while waiting), the chunk that runs here as it reports (:meth:`here`)."""

    def __init__(self, chunks: list[list], weights: Sequence[float] | None, progress: Progress | None):
        ends = list(itertools.accumulate(len(c) for c in chunks))  # the chunks are contiguous (split)
        per_item = [1.0] * ends[-1] if weights is None else [float(w) for w in weights]
        self._sizes = [sum(per_item[e - len(c) : e]) for c, e in zip(chunks, ends)]
        self._total = sum(self._sizes)
        self._progress = progress
        self._futures: list[tuple[int, Any]] = []
        self._mine = 0.0  # units done by the chunk running here

    def watch(self, futures: list, first: int = 0) -> list:
        """Count ``futures`` (of chunks ``first``, ``first + 1``, ...) when they are done; returns them."""
        self._futures = [(first + k, f) for k, f in enumerate(futures)]
        return futures

    def here(self, k: int) -> Progress | None:
        """The progress callback for chunk ``k`` running in this process."""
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


SPARE = 0.5
"""How much of one core other programs may have used, on average, for this process and its helpers to have a
core each: processes that take turns on a core do the work of one, and a split's own cost is a loss."""


class CpuMeter:
    """How much CPU the machine's other programs have used since the meter was made, in cores: the machine's
    busy time (``/proc/stat``; Linux) less this process's and its helpers' own, over the time passed."""

    def __init__(self, sample: Callable[[], tuple[float | None, float, float]] | None = None) -> None:
        self._sample = sample or _sample  # (machine busy s, this process's CPU s, a clock's s)
        self._start = self._sample()

    def others(self, helpers_cpu: float = 0.0) -> float | None:
        """Cores used by other programs on average since the meter was made (``helpers_cpu``: the CPU seconds
        of this process's helpers in that time); None where it cannot be measured."""
        busy, own, t = self._sample()
        if busy is None or self._start[0] is None or t <= self._start[2]:
            return None
        return max(0.0, (busy - self._start[0]) - (own - self._start[1]) - helpers_cpu) / (t - self._start[2])

    def spare(self, processes: int, helpers_cpu: float = 0.0) -> bool:
        """Whether the machine has had a core for each of ``processes`` (other programs' use at most
        cores - processes + :data:`SPARE`); True where it cannot tell."""
        others = self.others(helpers_cpu)
        return others is None or others <= (os.cpu_count() or 1) - processes + SPARE


def _sample() -> tuple[float | None, float, float]:
    return _busy_seconds(), time.process_time(), time.monotonic()


def _busy_seconds() -> float | None:
    """The machine's busy CPU time so far, in seconds over all cores (``/proc/stat``); None without it."""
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
    """``count`` local worker processes (``spawn``) started ahead of the work they will share: each imports dwl
    and runs ``warm`` (e.g. a tiny run that loads the compiled loops) while this process goes on with its own
    work, so that their start-up (about 1 s each) is not waited for.  :func:`run_chunks` with ``helpers`` runs
    one chunk in this process and one on each helper when that pays (:meth:`pays`).  A context manager:
    leaving it stops the processes."""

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
        """Whether every helper has started and warmed up (a failed warm-up counts as not ready)."""
        return all(f.done() and not f.cancelled() and f.exception() is None for f in self._warm)

    def pays(self) -> bool:
        """Whether sharing work now pays: every helper is ready (waiting for a start-up would not pay), and the
        machine has had a core for each process since they started (:meth:`CpuMeter.spare`)."""
        return self.ready() and self._meter.spare(self.count + 1, sum(f.result() for f in self._warm))

    def run(self, fn: Callable[..., Any], items: list, args: tuple = (),
            weights: Sequence[float] | None = None, progress: Progress | None = None) -> list[Any]:
        """``fn(*args, chunk)`` of ``count + 1`` chunks of ``items`` (:func:`split`): the first here, the others on
        the helpers.  ``progress``: see the module's docstring."""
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
    """A helper's warm-up: ``fn(*args)``; returns the helper's CPU seconds so far (its start-up)."""
    fn(*args)
    return time.process_time()


def _stop(futures: list) -> None:
    """Cancel the futures not started and tell the workers to stop (a cooperative Ctrl-C: between two steps)."""
    for f in futures:
        f.cancel()
    for child in multiprocessing.active_children():
        os.kill(child.pid, signal.SIGINT)


ORPHAN_POLL = 1.0
"""Seconds between a worker's looks at whether its parent is still there."""


def _worker_start() -> None:
    """Worker start-up: one BLAS/OpenMP thread per process (processes, not threads, are the parallelism),
    a cooperative Ctrl-C (:mod:`dwl_cli.cancel`), which stops the worker's runs between two steps, and a
    watch on its parent (:func:`_exit_with_parent`)."""
    for name in _THREAD_VARS:
        os.environ.setdefault(name, "1")
    cancel.install()
    parent = multiprocessing.parent_process()  # the process that spawned this one, even if it has gone already
    threading.Thread(target=_exit_with_parent, args=(parent.pid if parent else os.getppid(),), name="dwl-parent-watch",
                     daemon=True).start()


def _exit_with_parent(parent: int) -> None:
    """End this worker once its parent has gone (killed, say, with SIGTERM or SIGKILL, which leave a pool's
    processes behind, blocked on a result pipe nobody reads): nobody waits for its results any more.  What it
    was writing is a transaction not yet committed, which a killed process leaves as it was
    (:func:`dwl_cli.store.transaction`)."""
    while os.getppid() == parent:
        time.sleep(ORPHAN_POLL)
    os._exit(1)


def _results(futures: list, tally: _Tally | None = None) -> list[Any]:
    """The local workers' results in order (each reported to ``tally`` as it is done).  A Ctrl-C while waiting
    is passed on to the workers, which stop between two steps (a store they are committing is committed
    first); then it is raised here."""
    try:
        while wait(futures, timeout=_POLL, return_when=FIRST_EXCEPTION).not_done:
            cancel.check()
            if tally is not None:
                tally.report()
        cancel.check()
        if tally is not None:
            tally.report()
    except KeyboardInterrupt:
        _stop(futures)
        raise
    return [f.result() for f in futures]


def _call(fn: Callable[..., Any], args: tuple, chunk: list) -> Any:
    return fn(*args, chunk)


def check_scheduler(address: str) -> str:
    """Refuse a scheduler address that is not ``[scheme://]host:port``, or dask not being installed."""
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


def _on_dask(fn: Callable[..., Any], items: list, workers: int, address: str, args: tuple,
             weights: Sequence[float] | None = None, progress: Progress | None = None) -> list[Any]:
    check_scheduler(address)
    from distributed import Client  # lazy: optional, and slow at start-up time

    try:
        client = Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError) as err:
        raise WorkError(f"--scheduler: cannot reach the Dask scheduler at {address} ({err}); "
                        "start it (`dask scheduler`) or check the address.") from None
    try:
        threads = sum(client.nthreads().values())
        if not threads:
            raise WorkError(f"--scheduler: the Dask scheduler at {address} has no workers; start some "
                            f"(`dask worker {address}`) and retry.")
        chunks = split(items, max(workers, threads), weights)
        shared = client.scatter(list(args), hash=False) if args else []
        futures = client.map(_call, [fn] * len(chunks), [shared] * len(chunks), chunks, pure=False)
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
        raise WorkError(f"--scheduler: lost the Dask scheduler at {address} ({err}); nothing was written. "
                        "Retry when it is back.") from None
    finally:
        client.close()
