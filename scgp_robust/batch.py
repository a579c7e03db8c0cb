"""A job runner for many independent problems on joblib's backends.

What ``scgp-robust batch`` runs its rows with; it knows nothing about the
problems. A job is ``fn(*args)`` returning a JSON-serialisable dict, with
the row number it answers (`Job`). `run_jobs` runs the jobs of a
`backend_session` and yields ``(index, result)`` pairs:

Streaming
    Results are yielded as they complete (joblib's
    ``return_as="generator_unordered"``, one job per dispatch; Dask's
    ``as_completed``). Ray's joblib backend cannot return a generator, so
    there the jobs run in waves of twice the workers, each wave yielded when
    its last job ends. ``ordered=True`` yields in the jobs' order instead
    (results that finish early wait in memory).
Isolation
    An exception of any type in ``fn`` becomes that job's result
    ``{"status": "error", "error": "internal error: ..."}``. A worker that
    dies (``kill -9``, a segmentation fault, the kernel's out-of-memory
    killer) raises out of joblib (loky's ``TerminatedWorkerError``, Ray's
    ``ActorDiedError``) without saying which job it ran, and takes down the
    jobs it shared its pool with. So every job that was dispatched but not
    finished is run again alone, in a fresh worker, up to ``1 + retries``
    times: the jobs only caught in another's crash succeed, and a job whose
    worker also dies when it runs alone is reported, ``{"status": "error",
    "error": "worker failed: ..."}``. The jobs not yet dispatched go on in
    parallel. Dask fails the tasks a dying worker took down once they
    were on ``distributed.scheduler.allowed-failures + 1`` dead workers
    (``KilledWorker``), innocent ones too; they are run alone the same way,
    once the others are done. Ten jobs in a row failing
    that way mean the backend itself is broken: `BatchError`, without
    reporting them, so that a resumed run tries them again.
Threads
    Each job runs with ``threads`` threads for BLAS and OpenMP
    (threadpoolctl), OpenCV and the pairwise affinity's pool
    (`scgp_robust.pairwise.limit_threads`): the workers are the
    parallelism, and a job computes the same bits on every backend.

The backends: ``loky`` (processes; with one worker joblib runs the jobs in
this process, which no crash isolation can survive), ``threading`` and
``sequential`` (this process), ``dask`` (a ``dask.distributed`` scheduler
at an address, or a local cluster of ``n_jobs`` one-thread worker
processes; the jobs are Dask futures, see `_dask_round` for why not
joblib's Dask backend) and ``ray`` (a cluster at an address, or a local
instance of ``n_jobs`` CPUs, through ``ray.util.joblib``).
"""

from __future__ import annotations

import contextlib
import importlib
import json
import logging
import os
import re
import sys
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "BACKENDS",
    "BatchError",
    "Job",
    "Session",
    "backend_session",
    "run_jobs",
    "thread_limits",
    "read_results",
    "LineWriter",
    "MAX_FAILURE_STREAK",
    "describe",
]

#: Backends `backend_session` knows.
BACKENDS = ("loky", "threading", "sequential", "dask", "ray")
#: Jobs in a row whose worker died when they ran alone before the backend is
#: taken for broken.
MAX_FAILURE_STREAK = 10


class BatchError(RuntimeError):
    """The batch cannot go on: a backend is missing, unreachable or keeps failing."""


@dataclass(frozen=True)
class Job:
    """One job: ``fn(*args)`` answers row ``index``.

    Attributes
    ----------
    index : int
    args : tuple
        Picklable arguments of the job function.
    """

    index: int
    args: tuple


@dataclass(frozen=True)
class Session:
    """A configured backend (see `backend_session`).

    Attributes
    ----------
    backend : str
    n_jobs : int
        What ``joblib.Parallel`` is given (-1: every worker of the cluster).
    workers : int
        Jobs that run at once.
    in_process : bool
        The jobs run in this process (no isolation from hard crashes).
    streaming : bool
        The backend returns results as they complete.
    client : dask.distributed.Client or None
        The Dask client (the Dask backend submits its futures directly).
    """

    backend: str
    n_jobs: int
    workers: int
    in_process: bool
    streaming: bool
    client: Any = field(default=None, repr=False, compare=False)

    @property
    def isolation_n_jobs(self) -> int:
        """``n_jobs`` for a job run alone: loky gives one job in a worker only with 2 or more."""
        return max(2, self.workers) if self.backend == "loky" else self.n_jobs


# Terminal colour codes (Ray colours its task names): not for a JSON field.
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def _one_line(exc: BaseException) -> str:
    return " ".join(_ANSI.sub("", str(exc)).split()) or type(exc).__name__


def describe(exc: BaseException, limit: int | None = None) -> str:
    """``Type: message`` of an exception on one line, cut to ``limit`` characters.

    Parameters
    ----------
    exc : BaseException
    limit : int, optional

    Returns
    -------
    str
    """
    text = f"{type(exc).__name__}: {_one_line(exc)}"
    return text if limit is None or len(text) <= limit else text[: limit - 3] + "..."


def _cpu_count() -> int:
    import joblib

    return int(joblib.cpu_count())


def _resolve_n_jobs(n_jobs: int) -> int:
    """joblib's meaning of ``n_jobs``: -1 all CPUs, -2 all but one, ..."""
    if n_jobs == 0:
        raise ValueError("n_jobs must not be 0 (use -1 for all cores)")
    if n_jobs > 0:
        return n_jobs
    return max(1, _cpu_count() + 1 + n_jobs)


@contextlib.contextmanager
def backend_session(
    backend: str = "loky", *, n_jobs: int = -1, scheduler: str | None = None
) -> Iterator[Session]:
    """Configure joblib for ``backend`` (starting a local cluster if needed) inside a block.

    Parameters
    ----------
    backend : {"loky", "threading", "sequential", "dask", "ray"}
    n_jobs : int, default -1
        Workers, in joblib's convention (-1: all cores). For Dask and Ray
        without ``scheduler`` it sizes the local cluster (one-thread workers
        / CPUs); with one, a positive value caps the jobs that run at once.
    scheduler : str, optional
        Dask: the scheduler's address (``tcp://host:8786``). Ray: the
        cluster's (``auto``, ``ray://host:10001``). Only for these two.

    Yields
    ------
    Session

    Raises
    ------
    BatchError
        Dask or Ray not installed, or the cluster cannot be reached.
    ValueError
        An unknown backend, ``n_jobs`` 0, or ``scheduler`` with a local backend.
    """
    import joblib

    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if scheduler and backend not in ("dask", "ray"):
        raise ValueError(f"a scheduler address applies to dask and ray, not {backend}")
    workers = 1 if backend == "sequential" else _resolve_n_jobs(n_jobs)
    with contextlib.ExitStack() as stack:
        if backend == "dask":
            session = _dask_session(stack, n_jobs, workers, scheduler)
        elif backend == "ray":
            session = _ray_session(stack, n_jobs, workers, scheduler)
        else:
            stack.enter_context(joblib.parallel_config(backend=backend))
            session = Session(
                backend, 1 if backend == "sequential" else workers, workers,
                in_process=backend != "loky" or workers == 1, streaming=True,
            )
        yield session


def _restore_nanny_environ(stack: contextlib.ExitStack) -> None:
    """Give this process back the environment variables Dask's nannies set, when ``stack`` exits.

    A nanny writes its ``pre-spawn-environ`` (``OMP_NUM_THREADS=1`` and the
    like, meant for its worker) into the parent's ``os.environ`` and leaves
    it there, so after a Dask batch every later ``n_jobs`` of this process
    would be capped at one thread. Registered before the cluster starts, the
    restore runs after it has stopped (worker restarts set them again).
    """
    import dask

    keys = set(dask.config.get("distributed.nanny.pre-spawn-environ", {}) or {})
    keys |= set(dask.config.get("distributed.nanny.environ", {}) or {})
    before = {key: os.environ.get(key) for key in keys}

    def restore() -> None:
        for key, value in before.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value

    stack.callback(restore)


def _dask_session(stack: contextlib.ExitStack, n_jobs: int, workers: int,
                  scheduler: str | None) -> Session:
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise BatchError(
            "--backend dask needs dask.distributed: pip install 'scgp_robust[dask]'"
        ) from None
    try:
        if scheduler:
            client = stack.enter_context(Client(scheduler, set_as_default=False))
            total = sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values())
            par_n = n_jobs if n_jobs > 0 else -1
            workers = min(n_jobs, total) if n_jobs > 0 else max(total, 1)
        else:
            # One single-threaded worker process per job: the jobs limit their
            # own threads, and a crash takes down one job's process only. The
            # scheduler's HTTP server starts whatever the dashboard setting:
            # on a free port of this machine only, not 8787 on every interface.
            _restore_nanny_environ(stack)
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True,
                dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL,
            ))
            client = stack.enter_context(Client(cluster, set_as_default=False))
            par_n = -1
    except (OSError, TimeoutError) as exc:
        raise BatchError(f"cannot reach the Dask scheduler {scheduler}: {_one_line(exc)}") from None
    # The jobs go to Dask's futures, not joblib's Dask backend (see `_dask_round`).
    return Session("dask", par_n, workers, in_process=False, streaming=True, client=client)


def _ray_session(stack: contextlib.ExitStack, n_jobs: int, workers: int,
                 scheduler: str | None) -> Session:
    import joblib

    try:
        import ray
        from ray.util.joblib import register_ray
    except ImportError:
        raise BatchError("--backend ray needs ray: pip install 'scgp_robust[ray]'") from None
    register_ray()
    par_n = n_jobs if n_jobs > 0 else -1
    if not ray.is_initialized():
        quiet = {"logging_level": logging.ERROR, "log_to_driver": False}
        try:
            if scheduler:
                ray.init(address=scheduler, **quiet)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, **quiet)
                par_n = -1
        except (ConnectionError, OSError, TimeoutError, RuntimeError) as exc:
            raise BatchError(f"cannot start or reach Ray ({scheduler or 'local'}): "
                             f"{_one_line(exc)}") from None
        stack.callback(ray.shutdown)
    total = max(1, int(ray.cluster_resources().get("CPU", 1)))
    workers = min(par_n, total) if par_n > 0 else total
    stack.enter_context(joblib.parallel_config(backend="ray"))
    return Session("ray", par_n, workers, in_process=False, streaming=False)


# --------------------------------------------------------------------------- threads

_LIMIT_LOCK = threading.Lock()
_LIMIT_DEPTH = 0
_LIMIT_UNDO: list[Callable[[], Any]] = []
# threadpoolctl's controller lists the libraries loaded when it is made
# (about 25 ms); it is made again once more modules have been imported.
_CONTROLLER: tuple[int, Any] = (-1, None)


def _controller() -> Any:
    global _CONTROLLER
    n_modules, controller = _CONTROLLER
    if n_modules != len(sys.modules):
        try:
            from threadpoolctl import ThreadpoolController

            controller = ThreadpoolController()
        except Exception:  # pragma: no cover - threadpoolctl missing or broken
            controller = None
        _CONTROLLER = (len(sys.modules), controller)
    return controller


def _apply_limits(threads: int) -> list[Callable[[], Any]]:
    """Limit BLAS, OpenMP and OpenCV threads of this process; return the undo steps."""
    undo: list[Callable[[], Any]] = []
    controller = _controller()
    if controller is not None:
        with contextlib.suppress(Exception):
            undo.append(controller.limit(limits=threads).restore_original_limits)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None and hasattr(cv2, "setNumThreads"):
        with contextlib.suppress(Exception):
            before = int(cv2.getNumThreads())
            cv2.setNumThreads(threads)
            undo.append(lambda: cv2.setNumThreads(before))
    return undo


@contextlib.contextmanager
def thread_limits(threads: int, warm: Sequence[str] = ()) -> Iterator[None]:
    """Run a block with ``threads`` threads for BLAS, OpenMP, OpenCV and the pairwise pool.

    The library limits are process-wide: the first of several concurrent
    blocks (threads of one process) sets them and the last one restores
    them. The pairwise pool's limit is the calling thread's own.

    Parameters
    ----------
    threads : int
    warm : sequence of str
        Modules to import first, so that the native libraries they load
        (scikit-learn's OpenMP, OpenCV's BLAS) are loaded when the limits
        are set; one that fails to import is skipped.
    """
    global _LIMIT_DEPTH
    from .pairwise import limit_threads

    for name in warm:
        with contextlib.suppress(Exception):  # a missing extra is the job's to report
            importlib.import_module(name)
    with _LIMIT_LOCK:
        if _LIMIT_DEPTH == 0:
            _LIMIT_UNDO[:] = _apply_limits(threads)
        _LIMIT_DEPTH += 1
    try:
        with limit_threads(threads):
            yield
    finally:
        with _LIMIT_LOCK:
            _LIMIT_DEPTH -= 1
            if _LIMIT_DEPTH == 0:
                for step in reversed(_LIMIT_UNDO):
                    with contextlib.suppress(Exception):
                        step()
                _LIMIT_UNDO.clear()


# --------------------------------------------------------------------------- running


def _run_job(fn: Callable[..., dict], index: int, args: tuple, threads: int,
             warm: Sequence[str]) -> tuple[int, dict]:
    """What a worker runs: one job, every exception turned into its result."""
    with thread_limits(threads, warm):
        try:
            result = fn(*args)
        except (KeyboardInterrupt, GeneratorExit):
            raise
        except BaseException as exc:  # SystemExit from a library too: one job, not the batch
            result = {"status": "error",
                      "error": f"internal error: {type(exc).__name__}: {_one_line(exc)}"}
    if not isinstance(result, dict):
        result = {"status": "error",
                  "error": f"internal error: the job returned {type(result).__name__}, not a dict"}
    return index, result


def _round(fn: Callable[..., dict], queue: Sequence[Job], session: Session, threads: int,
           warm: Sequence[str], dispatched: list[int]) -> Iterator[tuple[int, dict, bool]]:
    """Run ``queue`` in parallel, yielding ``(index, result, died)``.

    Records in ``dispatched`` each job handed to the backend. Through
    joblib a dead worker raises out of the whole round (loky and Ray cannot
    tell which jobs it took down); Dask fails the futures it took down,
    which come out with ``died`` set and ``{"cause": exception}``.
    """
    import joblib

    if session.backend == "dask":
        yield from _dask_round(fn, queue, session, threads, warm, dispatched)
        return

    def tasks(jobs: Iterable[Job]) -> Iterator[Any]:
        for job in jobs:
            # joblib takes jobs from this generator as workers free up (also
            # from its callback thread): those taken and not returned are
            # the ones a dead worker may have taken down.
            dispatched.append(job.index)
            yield joblib.delayed(_run_job)(fn, job.index, job.args, threads, tuple(warm))

    if session.streaming:
        results = joblib.Parallel(
            n_jobs=session.n_jobs, return_as="generator_unordered", batch_size=1
        )(tasks(queue))
        with contextlib.closing(results):  # also on an early stop: cancels the rest
            for index, result in results:
                yield index, result, False
        return
    wave = 2 * session.workers
    with joblib.Parallel(n_jobs=session.n_jobs, batch_size=1) as parallel:  # one pool
        for start in range(0, len(queue), wave):
            for index, result in parallel(tasks(queue[start:start + wave])):
                yield index, result, False


def _dask_round(fn: Callable[..., dict], queue: Sequence[Job], session: Session, threads: int,
                warm: Sequence[str], dispatched: list[int]) -> Iterator[tuple[int, dict, bool]]:
    """The jobs as Dask futures, twice the workers in flight.

    Not joblib's Dask backend: when a task kills its workers (Dask's
    ``KilledWorker``, after ``distributed.scheduler.allowed-failures``
    more tries on other workers), that backend sets the error on a future
    joblib never looks at, and ``Parallel`` waits forever (joblib 1.6,
    distributed 2026.11, with ``return_as="list"`` too). Dask's own futures
    report the error on the job that caused it.
    """
    from itertools import islice

    from dask.distributed import as_completed

    client = session.client
    pending = iter(queue)
    futures: dict[Any, Job] = {}
    done: Any = None

    def submit(job: Job) -> None:
        future = _dask_submit(client, fn, job, threads, warm)
        futures[future] = job
        if done is not None:
            done.add(future)

    try:
        for job in islice(pending, 2 * session.workers):
            dispatched.append(job.index)
            submit(job)
        done = as_completed(list(futures), loop=client.loop)  # our client, not a default one
        for future in done:
            job = futures.pop(future)
            try:
                index, result = future.result()
            except Exception as exc:  # KilledWorker
                # Not necessarily this job's fault: the tasks waiting on a
                # worker die with it, and with few workers an innocent one
                # can share all of a crasher's deaths. It runs alone later.
                yield job.index, {"cause": exc}, True
            else:
                yield index, result, False
            for job in islice(pending, 1):
                dispatched.append(job.index)
                submit(job)
    finally:
        if futures:  # an early stop: nobody will read them
            with contextlib.suppress(Exception):
                client.cancel(list(futures))


def _dask_submit(client: Any, fn: Callable[..., dict], job: Job, threads: int,
                 warm: Sequence[str]) -> Any:
    import uuid

    return client.submit(_run_job, fn, job.index, job.args, threads, tuple(warm),
                         key=f"scgp-row-{job.index}-{uuid.uuid4().hex}", pure=False)


def _failed(cause: BaseException, runs: int, where: str) -> dict:
    return {
        "status": "error",
        "error": f"worker failed: {describe(cause)} ({where}, {runs} "
                 f"time{'s' if runs > 1 else ''})",
    }


def _alone(fn: Callable[..., dict], job: Job, session: Session, threads: int,
           warm: Sequence[str], retries: int) -> tuple[int, dict, bool]:
    """Run one job by itself in a worker; ``(index, result, died)``."""
    import joblib

    cause: BaseException | None = None
    for _attempt in range(1 + retries):
        try:
            if session.backend == "dask":
                index, result = _dask_submit(session.client, fn, job, threads, warm).result()
            else:
                [(index, result)] = joblib.Parallel(
                    n_jobs=session.isolation_n_jobs, batch_size=1
                )([joblib.delayed(_run_job)(fn, job.index, job.args, threads, tuple(warm))])
        except Exception as exc:  # the worker died again
            cause = exc
            continue
        return index, result, False
    return job.index, _failed(cause, 1 + retries, "also when the problem ran alone"), True


def _results(fn: Callable[..., dict], jobs: Sequence[Job], session: Session, threads: int,
             retries: int, warm: Sequence[str],
             on_worker_death: Callable[[BaseException, int], Any] | None,
             ) -> Iterator[tuple[int, dict, bool]]:
    """Every job's ``(index, result, died)``, in completion order, surviving dead workers."""
    queue = list(jobs)
    while queue:
        dispatched: list[int] = []
        received: set[int] = set()
        crashed: dict[int, BaseException] = {}  # Dask's failed futures
        failure: Exception | None = None
        try:
            for index, result, died in _round(fn, queue, session, threads, warm, dispatched):
                if died:
                    crashed[index] = result["cause"]
                    continue
                received.add(index)
                yield index, result, False
        except Exception as exc:  # a worker died (the jobs themselves never raise)
            failure = exc
        taken = set(dispatched)
        if failure is None:
            suspects = [job for job in queue if job.index in crashed]
            rest: list[Job] = []
        else:
            suspects = [job for job in queue if job.index in taken and job.index not in received]
            if not suspects:
                raise BatchError(f"the {session.backend} backend failed before running a "
                                 f"problem: {describe(failure, 300)}") from failure
            rest = [job for job in queue if job.index not in taken]
        if suspects and on_worker_death is not None:
            on_worker_death(failure or next(iter(crashed.values())), len(suspects))
        for job in suspects:
            # Alone, so that a death can only be this job's; while the rest
            # waits, which a crash-free batch never does.
            yield _alone(fn, job, session, threads, warm, retries)
        queue = rest


def run_jobs(
    fn: Callable[..., dict],
    jobs: Iterable[Job],
    *,
    session: Session,
    threads: int = 1,
    retries: int = 0,
    ordered: bool = False,
    warm: Sequence[str] = (),
    on_worker_death: Callable[[BaseException, int], Any] | None = None,
) -> Iterator[tuple[int, dict]]:
    """Run every job on ``session``'s backend; yield ``(index, result)`` as they complete.

    Parameters
    ----------
    fn : callable
        A module-level function (workers import it by name) returning a
        JSON-serialisable dict.
    jobs : iterable of Job
        Distinct indices.
    session : Session
        From `backend_session`.
    threads : int, default 1
        Threads per job (see `thread_limits`).
    retries : int, default 0
        Extra runs, alone, of a job whose worker died when it ran alone.
    ordered : bool, default False
        Yield in the order of ``jobs`` instead of completion order.
    warm : sequence of str
        Modules a worker imports before it limits its threads (see
        `thread_limits`).
    on_worker_death : callable, optional
        Called with the exception and the number of jobs to run again alone
        when a worker dies.

    Yields
    ------
    index : int
    result : dict
        ``fn``'s result, or ``{"status": "error", "error": ...}`` when it
        raised or its worker died (see the module docstring).

    Raises
    ------
    BatchError
        The backend failed before any job ran, or `MAX_FAILURE_STREAK` jobs
        in a row died when run alone (those are not yielded).
    ValueError
        Two jobs with one index, or a negative ``threads`` / ``retries``.
    """
    jobs = list(jobs)
    position = {job.index: k for k, job in enumerate(jobs)}
    if len(position) != len(jobs):
        raise ValueError("every job needs its own index")
    if threads < 1 or retries < 0:
        raise ValueError(f"threads must be >= 1 and retries >= 0, got {threads} and {retries}")
    pending: dict[int, tuple[int, dict]] = {}
    next_position = 0
    # Deaths are yielded only once something succeeds after them: a long
    # streak of them is a broken backend, and is not reported row by row.
    streak: list[tuple[int, dict]] = []

    def emit(item: tuple[int, dict]) -> Iterator[tuple[int, dict]]:
        nonlocal next_position
        if not ordered:
            yield item
            return
        pending[position[item[0]]] = item
        while next_position in pending:
            yield pending.pop(next_position)
            next_position += 1

    results = _results(fn, jobs, session, threads, retries, warm, on_worker_death)
    with contextlib.closing(results):
        for index, result, died in results:
            if died:
                streak.append((index, result))
                if len(streak) >= MAX_FAILURE_STREAK:
                    raise BatchError(
                        f"stopping: {len(streak)} problems in a row failed in their worker "
                        f"even when run alone, so the {session.backend} backend looks broken "
                        f"(last: {result['error'][:300]}). Fix it and run again with --resume."
                    )
                continue
            for item in [*streak, (index, result)]:
                yield from emit(item)
            streak.clear()
        for item in streak:
            yield from emit(item)


# --------------------------------------------------------------------------- results files


def read_results(path: str | os.PathLike) -> dict[int, dict]:
    """The rows already in a JSON-lines results file, for resuming into it.

    An incomplete last line (the writer was killed in the middle of it) is
    cut off the file; every complete line is kept.

    Parameters
    ----------
    path : str or path-like
        A file of JSON objects, one per line, each with an integer
        ``"index"``. A missing file has no rows.

    Returns
    -------
    dict
        ``index -> {"inputs": ..., "status": ..., "task": ...}`` of each row
        (None for a field the line lacks).

    Raises
    ------
    BatchError
        A complete line that is not such an object.
    """
    p = Path(path)
    rows: dict[int, dict] = {}
    if not p.exists():
        return rows
    end = 0  # offset after the last complete line
    with open(p, "rb") as fh:
        for lineno, raw in enumerate(fh, 1):
            if not raw.endswith(b"\n"):
                break  # torn: cut below
            end += len(raw)
            if not raw.strip():
                continue
            try:
                obj = json.loads(raw)
            except ValueError:
                obj = None
            index = obj.get("index") if isinstance(obj, dict) else None
            if isinstance(index, bool) or not isinstance(index, int) or index < 0:
                raise BatchError(f"{p}: line {lineno} is not a batch result (a JSON object with "
                                 "an \"index\"); --resume appends only to such a file")
            rows[index] = {k: obj.get(k) for k in ("inputs", "status", "task")}
    if end < p.stat().st_size:
        with open(p, "r+b") as fh:
            fh.truncate(end)
    return rows


class LineWriter:
    """Writes whole lines to a file (created or emptied by the first line) or a text stream.

    Each line goes to the file in one unbuffered write, so a run that is
    killed leaves complete lines and at most one incomplete last line,
    which `read_results` removes.

    Parameters
    ----------
    path : str or path-like, optional
        The file; None writes to ``stream``.
    append : bool, default False
        Append to an existing file instead of replacing it.
    stream : text stream, optional
        Default ``sys.stdout``.
    """

    def __init__(self, path: str | os.PathLike | None = None, *, append: bool = False,
                 stream: Any = None) -> None:
        self._path = None if path is None else Path(path)
        self._append = append
        self._stream = stream
        self._fh: Any = None

    def write(self, line: str) -> None:
        """Write ``line`` and a newline."""
        if self._path is None:
            stream = self._stream if self._stream is not None else sys.stdout
            stream.write(line + "\n")
            stream.flush()
            return
        if self._fh is None:
            self._fh = open(self._path, "ab" if self._append else "wb", buffering=0)  # noqa: SIM115
        data = memoryview((line + "\n").encode("utf-8"))
        while data:
            data = data[self._fh.write(data):]

    def close(self) -> None:
        """Close the file; one that no line reached is left as it was."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
