"""Spread independent chunks of work over local processes or a Dask cluster (DESIGN §7).

:func:`run_chunks` is the one way every command parallelises: it splits the
items (run indices, repeat indices or seeds) into contiguous chunks, calls
``fn(*args, chunk)`` once per chunk and returns the results in chunk order.

* ``workers=1`` and no scheduler: one chunk, run in this process (no pickling).
* ``workers=N``: up to N chunks over a :class:`~concurrent.futures.ProcessPoolExecutor`
  of fresh (``spawn``) processes, so nothing of the parent's threads or open
  files is inherited.
* ``scheduler=ADDRESS``: the chunks go to a running Dask distributed scheduler
  (``pip install 'dwl[dask]'``), as many as the cluster has threads (or
  ``workers``, whichever is larger).  The cluster's workers must be able to
  import ``dwl_cli`` and, for ``reproduce``, to reach the output directory.

A run draws its numbers from (seed, namespace, run index) only, so the merged
result is bit-identical to the serial one whatever the executor or chunking.
``fn`` must be a top-level (picklable) function.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import time
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Sequence, TypeVar

from dwl_cli import cancel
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


def split(items: Sequence[T], parts: int) -> list[list[T]]:
    """``items`` as at most ``parts`` contiguous, non-empty chunks of near-equal size, in order."""
    items = list(items)
    parts = max(1, min(parts, len(items)))
    size, extra = divmod(len(items), parts)
    out, start = [], 0
    for k in range(parts):
        end = start + size + (1 if k < extra else 0)
        out.append(items[start:end])
        start = end
    return [c for c in out if c]


def run_chunks(fn: Callable[..., Any], items: Sequence[Any], workers: int = 1, scheduler: str | None = None,
               args: tuple = ()) -> list[Any]:
    """``[fn(*args, chunk) for chunk in chunks]``, the chunks of ``items`` run on the chosen executor."""
    check_workers(workers)
    items = list(items)
    if not items:
        return []
    if scheduler is not None:
        return _on_dask(fn, items, workers, scheduler, args)
    if workers == 1:
        return [fn(*args, items)]
    chunks = split(items, workers)
    try:
        with ProcessPoolExecutor(max_workers=len(chunks), mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_worker_start) as pool:
            return _results([pool.submit(_call, fn, args, c) for c in chunks])
    except BrokenProcessPool:
        raise WorkError(f"--workers {workers}: a worker process died (out of memory or killed?); "
                        "nothing was written. Retry with fewer --workers.") from None


def _worker_start() -> None:
    """Worker start-up: one BLAS/OpenMP thread per process (processes, not threads, are the parallelism),
    and a cooperative Ctrl-C (:mod:`dwl_cli.cancel`), which stops the worker's runs between two steps."""
    for name in _THREAD_VARS:
        os.environ.setdefault(name, "1")
    cancel.install()


def _results(futures: list) -> list[Any]:
    """The local workers' results in order.  A Ctrl-C while waiting is passed on to the workers, which stop
    between two steps (a store they are committing is committed first); then it is raised here."""
    try:
        while wait(futures, timeout=_POLL, return_when=FIRST_EXCEPTION).not_done:
            cancel.check()
        cancel.check()
    except KeyboardInterrupt:
        for f in futures:
            f.cancel()
        for child in multiprocessing.active_children():
            os.kill(child.pid, signal.SIGINT)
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
                         "run `pip install 'dwl[dask]'` or drop --scheduler.") from None
    try:
        scheme, loc = parse_address(address)
        if scheme in ("tcp", "tls", "ws", "wss"):
            parse_host_port(loc)
    except (ValueError, TypeError) as err:
        raise InputError(f"--scheduler: '{address}' is not a scheduler address ({err}); "
                         "expected e.g. tcp://host:8786.") from None
    return address


def _on_dask(fn: Callable[..., Any], items: list, workers: int, address: str, args: tuple) -> list[Any]:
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
        chunks = split(items, max(workers, threads))
        shared = client.scatter(list(args), hash=False) if args else []
        futures = client.map(_call, [fn] * len(chunks), [shared] * len(chunks), chunks, pure=False)
        try:
            while not all(f.done() for f in futures):
                cancel.check()
                time.sleep(_POLL)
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
