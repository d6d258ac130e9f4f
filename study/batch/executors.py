"""Where the study's tasks run: here (one worker), in local worker processes (loky), or on an
existing Dask cluster. Each runner takes a function and its argument tuples and yields the results
as they finish, in any order.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
import warnings
from concurrent.futures import CancelledError
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from study.batch.files import StudyError

#: Seconds to wait for a Dask scheduler to answer, and then for a worker to join it.
SCHEDULER_TIMEOUT_S = 5.0
#: How often a local worker checks that the process that started it is still alive [s].
PARENT_POLL_S = 0.2


def _exit_with_parent(parent_pid: int) -> None:
    """Worker initializer: end this worker soon after its parent dies, however it died.

    loky's workers otherwise wait for work from a dead parent for minutes (SIGKILL gives the
    parent no chance to stop them). A daemon thread watches for the kernel re-parenting us.
    """
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


#: Peak resident memory of one local worker process [GiB], 0.34 GiB measured: psutil's
#: memory_full_info().rss of each loky worker, polled every 0.1 s through 'acstudy run --workers 2'
#: and '--workers 4' of a study of every scenario on SC03 (596-s runs): 0.30 GiB per worker, and
#: 0.34 GiB with clutch_treatments = ["exact"]. Their unique memory (USS) is 0.15-0.19 GiB; the rest
#: is shared libraries, counted whole here to stay on the safe side. (8 workers peaking at 2.76 GiB
#: in all is 0.345 GiB each.)
WORKER_PEAK_GIB = 0.35
GIB = 2 ** 30


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask, else the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def available_memory_bytes() -> int | None:
    """Memory available for new processes: the kernel's estimate (MemAvailable), or less if a
    cgroup v2 memory limit leaves less; None if neither can be read."""
    try:
        import psutil
        available = psutil.virtual_memory().available
    except Exception:   # no psutil (it comes with dask) or no /proc: no check
        return None
    try:
        limit = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        used = int(Path("/sys/fs/cgroup/memory.current").read_text())
        if limit != "max":
            available = min(available, int(limit) - used)
    except (OSError, ValueError):
        pass
    return available


def check_local_workers(workers: int, named: str) -> str | None:
    """Refuse (StudyError) ``workers`` local worker processes that the available memory cannot
    hold at :data:`WORKER_PEAK_GIB` each; return a one-line warning if they outnumber the usable
    cores, else None. ``named`` says where the count came from (e.g. '--workers 64')."""
    if workers <= 1:   # one worker runs in this process (an FMU's in one more, at most)
        return None
    available = available_memory_bytes()
    need = workers * WORKER_PEAK_GIB * GIB
    if available is not None and need > available:
        fit = max(1, int(available // (WORKER_PEAK_GIB * GIB)))
        raise StudyError(f"{named}: {workers} worker processes would need about {need / GIB:.1f} GiB of memory "
                         f"at their peak ({WORKER_PEAK_GIB:g} GiB each), but {available / GIB:.1f} GiB is "
                         f"available here; use at most {fit} workers")
    cores = usable_cores()
    if workers > cores:
        return (f"warning: {named}: {workers} workers on {cores} CPU core(s); they take turns on the cores, "
                f"so more than {cores} is no faster")
    return None


class WorkerDied(RuntimeError):
    """A local worker process died while running a job (killed, or crashed in native code such
    as an FMU's binary): its job returned nothing."""


def local_results(fn: Callable, jobs: list[tuple], workers: int) -> Iterator:
    """``fn(*args)`` for each job: in this process with one worker, else in loky processes
    that die with this one. Closing the iterator early stops the workers; a worker that dies
    raises :class:`WorkerDied` (the jobs that finished have been yielded)."""
    if workers == 1:
        for args in jobs:
            yield fn(*args)
        return
    from joblib import Parallel, delayed
    from joblib.externals.loky.process_executor import TerminatedWorkerError
    parallel = Parallel(n_jobs=workers, backend="loky", return_as="generator_unordered", batch_size=1,
                        initializer=_exit_with_parent, initargs=(os.getpid(),))
    results = parallel(delayed(fn)(*args) for args in jobs)
    try:
        # Not ``yield from``: that would hand this generator's close() straight to joblib's,
        # whose cancel warning would then be printed before the filter below is in place.
        for result in results:
            yield result
    except TerminatedWorkerError as exc:
        raise WorkerDied(_exit_codes(exc)) from None
    finally:
        with warnings.catch_warnings():   # cancelling what is left is what closing early asks for
            # joblib's message starts with the tasks cancelled, or with those finished but not
            # consumed ("... Additionally, N tasks ..."): match what every variant says.
            warnings.filterwarnings("ignore", message=r".*You could benefit from adjusting the input task iterator",
                                    category=UserWarning)
            results.close()  # joblib aborts the remaining tasks and terminates the workers


def _exit_codes(exc: Exception) -> str:
    """The worker exit codes loky reports, e.g. 'SIGKILL(-9)', or its first line."""
    import re
    found = re.search(r"exit codes of the workers are \{([^}]*)\}", str(exc))
    return f"exit code {found.group(1)}" if found else str(exc).splitlines()[0]


def isolated_result(fn: Callable, args: tuple):
    """``fn(*args)`` in a worker process of its own (loky's, reused while it lives); raises
    :class:`WorkerDied` if that process dies."""
    return next(local_results(fn, [args], 2))


def isolated_results(fn: Callable, jobs: list[tuple]) -> Iterator:
    """One worker, but not this process: each job in turn in a worker process (an FMU plant
    that crashes must not take the study's own process with it)."""
    for args in jobs:
        yield isolated_result(fn, args)


def check_scheduler_address(address: str) -> None:
    """A one-line error unless ``address`` is a Dask scheduler address with a host and port."""
    from distributed.comm.addressing import get_address_host_port
    try:
        host, port = get_address_host_port(address)
        if not host or not 0 < port < 65536:
            raise ValueError("expected a host and a port in 1-65535")
    except ValueError as exc:
        raise StudyError(f"--scheduler {address!r}: not a Dask scheduler address ({exc}); "
                         "expected e.g. tcp://10.0.0.5:8786") from None


@contextmanager
def dask_client(address: str):
    """A client of the scheduler at ``address`` that has at least one worker; every failure is
    one StudyError within SCHEDULER_TIMEOUT_S (distributed's own log would repeat it as tracebacks,
    so it is quiet while the client lives)."""
    check_scheduler_address(address)
    from distributed import Client
    log = logging.getLogger("distributed")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        try:
            client = Client(address, timeout=SCHEDULER_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise StudyError(f"cannot reach the Dask scheduler at {address} within "
                             f"{SCHEDULER_TIMEOUT_S:.0f} s ({exc})") from None
        try:
            try:
                client.wait_for_workers(1, timeout=SCHEDULER_TIMEOUT_S)
            except TimeoutError:
                raise StudyError(f"the Dask scheduler at {address} has no workers (none joined within "
                                 f"{SCHEDULER_TIMEOUT_S:.0f} s); start one with 'dask worker {address}'") from None
            yield client
        finally:
            client.close(timeout=SCHEDULER_TIMEOUT_S)
    finally:
        log.setLevel(level)


#: How often a Dask run with nothing finishing asks the scheduler how many workers it has [s].
WORKER_POLL_S = 1.0


def _worker_count(client) -> int | None:
    """Workers the scheduler has now, or None if it does not answer within a poll."""
    try:
        return len(client.sync(client.scheduler.ncores, callback_timeout=WORKER_POLL_S))
    except (OSError, TimeoutError):
        return None   # the scheduler is going away: its futures are cancelled, reported below


def dask_results(client, fn: Callable, jobs: list[tuple], notice: Callable[[str], None] = lambda text: None,
                 clock: Callable[[], float] = time.monotonic) -> Iterator:
    """``fn(*args)`` for each job on the cluster's workers (never in this process).

    When every worker has left (killed, or shut down) and none has joined for
    :data:`SCHEDULER_TIMEOUT_S`, ``notice`` gets one line saying so; the run waits, and goes
    on (with a second line) as soon as a worker joins."""
    from distributed import KilledWorker, as_completed
    futures = [client.submit(fn, *args, pure=False) for args in jobs]
    address = client.scheduler.address
    pending = as_completed(futures, loop=client.loop)
    left, without_workers_since, told, polled = len(futures), None, False, -math.inf
    try:
        while left:
            ready = pending.next_batch(block=False)
            for future in ready:
                left -= 1
                try:
                    yield future.result()
                except KilledWorker as exc:  # the job's worker died each time Dask tried it
                    client.cancel(futures)
                    raise WorkerDied(f"Dask worker killed: {str(exc).splitlines()[0]}") from None
            if ready:   # some worker is at work
                count = 1
            elif clock() - polled >= WORKER_POLL_S:
                polled = clock()
                count = _worker_count(client)
            else:
                count = None
            if count == 0:
                without_workers_since = polled if without_workers_since is None else without_workers_since
                if not told and polled - without_workers_since >= SCHEDULER_TIMEOUT_S:
                    told = True
                    notice(f"the Dask scheduler at {address} has had no workers for "
                           f"{polled - without_workers_since:.0f} s; waiting for one to join (start one "
                           f"with 'dask worker {address}'; Ctrl-C stops, finished tasks are kept)")
            elif count:
                if told:
                    notice(f"a worker joined the Dask scheduler at {address}; going on")
                without_workers_since, told = None, False
            if not ready:
                time.sleep(0.05)
    except (CancelledError, OSError) as exc:  # the scheduler went away: futures are cancelled
        reason = str(exc).splitlines()[0]
        raise StudyError(f"lost the Dask scheduler at {address} ({reason}); finished "
                         "tasks are kept, run again to resume") from None
