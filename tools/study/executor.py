"""The one executor of the study: a picklable job function run over many argument tuples, on local
worker processes (`concurrent.futures`) or on a Ray cluster, with one progress display.

Both back-ends set a worker up once (`init_worker`: Ctrl-C is the parent's to handle, one OpenMP
thread per worker) and keep a few jobs in flight. A job that raised, or whose worker process died,
comes back as a `Failed` in place of its result, so no job is ever silently lost; what to do with it
is the caller's (the study records it as an error and runs it again on the next pass). Locally a
dead worker breaks the whole pool: every job running in it fails and a new pool carries on, at most
`MAX_POOL_RESTARTS` times per executor. On Ray a dead worker fails only its own task (no retry).
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

MAX_POOL_RESTARTS = 3
PROGRESS_STEP_PERCENT = 10
RAY_INSTALL = 'pip install "ray[default]"'


class RayNotInstalled(ImportError):
    """A Ray address was given but the `ray` package is missing."""


@dataclass(frozen=True)
class Failed:
    """What a job that produced no result yields: its worker died, or it raised `exception`."""

    message: str
    exception: BaseException | None = None
    worker_died: bool = False


def init_worker(parent_pid: int | None = None) -> None:
    """Set up a worker process, once, before its first job (both back-ends); a local worker also ends itself
    when `parent_pid` (the process that started the pool) is gone, e.g. killed with SIGKILL."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if parent_pid is not None:
        threading.Thread(target=_exit_with, args=(parent_pid,), name="parent-watch", daemon=True).start()


def _exit_with(pid: int, period_s: float = 1.0) -> None:
    """Exit this process once `pid` no longer exists (an orphaned worker would otherwise run on)."""
    while True:
        time.sleep(period_s)
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:
            pass  # exists, another user's: cannot happen for our parent, but is not a death either


class Progress:
    """tqdm with ETA on a terminal; otherwise one plain line per `PROGRESS_STEP_PERCENT` % (logs, CI)."""

    def __init__(
        self,
        total: int,
        stream: Any = None,
        enabled: bool = True,
        *,
        label: str = "progress",
        unit: str = "job",
    ):
        self.total = total
        self.stream = stream if stream is not None else sys.stderr
        self.label, self.unit = label, unit
        self.count = 0
        self.started = time.perf_counter()
        self._bar = None
        self.enabled = enabled and total > 0
        if self.enabled and getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit=unit, file=self.stream, dynamic_ncols=True, desc=label)
        self._step = max(1, math.ceil(total * PROGRESS_STEP_PERCENT / 100))
        self._next_line = self._step

    def update(self) -> None:
        self.count += 1
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update()
        elif self.count >= self._next_line or self.count == self.total:
            self._next_line = self.count + self._step
            from tqdm import tqdm

            elapsed = time.perf_counter() - self.started
            rate = self.count / elapsed if elapsed > 0 else 0.0
            eta = (self.total - self.count) / rate if rate > 0 else 0.0
            print(
                f"{self.label}: {self.count}/{self.total} {self.unit}s ({100 * self.count / self.total:.0f} %), "
                f"{tqdm.format_interval(elapsed)} elapsed, {rate:.2f} {self.unit}s/s, ETA {tqdm.format_interval(eta)}",
                file=self.stream,
                flush=True,
            )

    def postfix(self, text: str) -> None:
        """A note after the bar (the last job's outcome); the plain lines leave it out."""
        if self._bar is not None:
            self._bar.set_postfix_str(text)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


class _LocalBackend:
    """Local worker processes; a dead worker breaks the pool, which is rebuilt on the next submit."""

    def __init__(self, job: Callable[..., Any], workers: int, preload: Sequence[str]):
        self.preload = list(preload)
        self.job = job
        self.workers = workers
        self.capacity = 2 * workers  # a few queued ahead; not more, so a crash or Ctrl-C loses little
        self.description = f"{workers} local process{'es' if workers != 1 else ''}"
        self.restarts = 0
        self._broken = False
        self._pool = self._new_pool()

    def _new_pool(self) -> Any:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # Workers fork from a clean server process, not from this one: a parent that has started threads
        # (Ray's gRPC, the Foxglove SDK's runtime) cannot be forked safely. The server imports `preload`
        # once, so each worker starts with it.
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(self.preload)
        return ProcessPoolExecutor(
            max_workers=self.workers, mp_context=context, initializer=init_worker, initargs=(os.getpid(),)
        )

    def submit(self, args: tuple) -> Any:
        if self._broken:
            self.restarts += 1
            if self.restarts > MAX_POOL_RESTARTS:
                raise RuntimeError(f"worker processes died {self.restarts} times; giving up this pass")
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
            self._broken = False
        return self._pool.submit(self.job, *args)

    def wait(self, handles: Iterable[Any]) -> list[Any]:
        from concurrent.futures import FIRST_COMPLETED
        from concurrent.futures import wait as wait_futures

        done, _ = wait_futures(list(handles), return_when=FIRST_COMPLETED)
        return list(done)

    def outcome(self, handle: Any) -> Any:
        from concurrent.futures.process import BrokenProcessPool

        try:
            return handle.result()
        except BrokenProcessPool as exc:
            self._broken = True
            return Failed(f"worker process died ({exc})", exc, worker_died=True)
        except Exception as exc:
            return Failed(f"{type(exc).__name__}: {exc}", exc)

    def close(self, abort: bool) -> None:
        if abort:
            # Our own worker processes: stop them rather than wait for their jobs.
            processes = getattr(self._pool, "_processes", None) or {}
            for process in list(processes.values()):
                process.terminate()
        self._pool.shutdown(wait=True, cancel_futures=True)


class _Done:
    """The handle of a job that already ran (hashable by identity, as the executor's handles must be)."""

    def __init__(self, value: Any) -> None:
        self.value = value


class _InProcessBackend:
    """Jobs run one at a time in this process, as a debugger or profiler wants them (`in_process=True`)."""

    def __init__(self, job: Callable[..., Any]):
        self.job = job
        self.capacity = 1
        self.description = "this process"

    def submit(self, args: tuple) -> Any:
        try:
            return _Done(self.job(*args))
        except Exception as exc:
            return _Done(Failed(f"{type(exc).__name__}: {exc}", exc))

    def wait(self, handles: Iterable[Any]) -> list[Any]:
        return list(handles)

    def outcome(self, handle: Any) -> Any:
        return handle.value

    def close(self, abort: bool) -> None:
        pass


class _RayBackend:
    """A Ray cluster: one task per job, `capacity` in flight; a dead worker fails only its task."""

    def __init__(self, job: Callable[..., Any], address: str, workers: int):
        try:
            import ray
        except ImportError:
            raise RayNotInstalled(f"the Ray back-end needs the 'ray' package: {RAY_INSTALL}") from None
        self.ray = ray
        self.capacity = workers
        self.description = f"Ray at {address} ({workers} in flight)"
        # A cluster started for this run alone gets no dashboard: it saves seconds and a dozen processes.
        own = {"include_dashboard": False} if address == "local" else {}
        ray.init(
            address=address,
            ignore_reinit_error=True,
            runtime_env={"worker_process_setup_hook": init_worker},
            **own,
        )
        self._remote = ray.remote(num_cpus=1, max_retries=0)(job)

    def submit(self, args: tuple) -> Any:
        return self._remote.remote(*args)

    def wait(self, handles: Iterable[Any]) -> list[Any]:
        ready, _ = self.ray.wait(list(handles), num_returns=1)
        return list(ready)

    def outcome(self, handle: Any) -> Any:
        from ray.exceptions import RayTaskError

        try:
            return self.ray.get(handle)
        except Exception as exc:  # WorkerCrashedError, RayTaskError (the job raised), NodeDiedError, …
            died = not isinstance(exc, RayTaskError)
            return Failed(f"Ray task failed ({type(exc).__name__}: {exc})", exc, worker_died=died)

    def close(self, abort: bool) -> None:
        self.ray.shutdown()  # the driver's tasks end with it


class Executor:
    """Run `job(*args)` for every `args`, on `workers` local processes or, with `ray` (an address such
    as "auto", "ray://head:10001" or "local"), on a Ray cluster with `workers` tasks in flight.

    `preload` names modules the local workers' fork server imports once (each worker starts with them).
    `in_process=True` runs the jobs here, one at a time (what `--workers 1` means for dataset builds and presets).
    Use as a context manager: leaving it on an exception stops the local workers at once.
    """

    def __init__(
        self,
        job: Callable[..., Any],
        workers: int = 2,
        ray: str | None = None,
        preload: Sequence[str] = (),
        in_process: bool = False,
    ) -> None:
        self._backend: _LocalBackend | _RayBackend | _InProcessBackend
        if ray:
            self._backend = _RayBackend(job, ray, workers)
        elif in_process:
            self._backend = _InProcessBackend(job)
        else:
            self._backend = _LocalBackend(job, workers, preload)
        self._closed = False

    @property
    def description(self) -> str:
        return self._backend.description

    def run(
        self, items: Iterable[tuple], progress: Progress | None = None, ordered: bool = False
    ) -> Iterator[tuple[tuple, Any]]:
        """Yield (args, result or `Failed`) per job: as they finish, or with `ordered` in input order."""
        backend = self._backend
        queue = deque(enumerate(items))
        inflight: dict[Any, tuple[int, tuple]] = {}
        finished: dict[int, tuple[tuple, Any]] = {}
        next_index = 0
        while queue or inflight:
            while queue and len(inflight) < backend.capacity:
                index, args = queue.popleft()
                inflight[backend.submit(args)] = (index, args)
            for handle in backend.wait(inflight):
                index, args = inflight.pop(handle)
                outcome = backend.outcome(handle)
                if progress is not None:
                    progress.update()
                if not ordered:
                    yield args, outcome
                    continue
                finished[index] = (args, outcome)
                while next_index in finished:
                    yield finished.pop(next_index)
                    next_index += 1

    def close(self, abort: bool = False) -> None:
        """Release the workers: wait for the running jobs, or with `abort` stop them."""
        if not self._closed:
            self._closed = True
            self._backend.close(abort=abort)

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        self.close(abort=exc_type is not None)
