"""Run many experiments: serially, on a bounded local process pool (default), or on Ray.

Each run is independent (its own folder, seed and lock), so a sweep is a map over configs. Runs
that already have ``DONE`` (and whose files check out) are skipped without starting a worker; an
interrupted run resumes from its checkpoint. A failing run does not stop the others: the sweep
finishes what it can and then raises :class:`SweepFailed` listing every failure.

The local pool runs each run in its own spawned process (at most ``workers`` at a time): a run
whose process dies (killed, out of memory) is reported as that run dying while the others go on,
and every run's process dies with the sweep (``PR_SET_PDEATHSIG``), so killing a sweep leaves no
run behind.

One thread per worker: on these 2-core machines two 1-thread processes beat one 2-thread process by
1.4-1.9x (environment.md), so ``workers`` defaults to the number of cores.
"""

from __future__ import annotations

import ctypes
import os
import signal
import socket
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing import get_context
from multiprocessing.connection import wait
from pathlib import Path

from .checks import check_choice
from .config import ExperimentConfig

BACKENDS = ("serial", "pool", "ray")


class SweepFailed(RuntimeError):
    """Some runs failed; the others finished. ``.failures`` maps run folder -> why, in one line
    (``sweep``'s ``explain``); ``.tracebacks`` run folder -> the traceback, where there is one."""

    def __init__(self, failures: dict[str, tuple[str, str]]):
        self.failures = {folder: why for folder, (why, _) in failures.items()}
        self.tracebacks = {folder: tb for folder, (_, tb) in failures.items() if tb}
        lines = "\n".join(f"  {k}: {why}" for k, why in self.failures.items())
        super().__init__(f"{len(failures)} run(s) failed:\n{lines}")


def class_and_message(err: BaseException) -> str:
    """The default ``explain`` of a failed run: the error's class and message, in one line."""
    return f"{type(err).__name__}: {'; '.join(str(err).strip().splitlines())}"


@dataclass
class Job:
    config: dict
    folder: str


def _run_job(job: Job, threads: int = 1) -> str:
    """Worker entry point (module level so it pickles): run one config in its folder."""
    from . import set_threads
    from .experiment import run

    set_threads(threads)
    run(ExperimentConfig.from_dict(job.config), out_dir=job.folder, progress=False)
    return job.folder


def plan(configs: list[ExperimentConfig], results_root: str | Path) -> list[Job]:
    """Validate every config first (nothing runs if one is bad, or if a finished folder holds
    another config); return the jobs still to run."""
    from .experiment import check_config
    from .results import check_finished

    records = [check_config(cfg) for cfg in configs]
    folders = [cfg.run_dir(results_root) for cfg in configs]
    if len(set(folders)) != len(folders):
        dup = sorted({str(f) for f in folders if folders.count(f) > 1})
        raise ValueError(f"two configs write the same folder: {dup}")
    todo = []
    for cfg, folder, record in zip(configs, folders, records, strict=True):
        # a finished run of another config, or damaged beyond repair: stop; damaged metrics
        # that its checkpoint can rebuild: the run's worker rebuilds them
        if (folder / "DONE").exists() and check_finished(folder, record, cfg.budget.outer):
            continue
        todo.append(Job(cfg.to_dict(), str(folder)))
    return todo


def sweep(
    configs: list[ExperimentConfig],
    results_root: str | Path = "results",
    backend: str = "pool",
    workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    explain: Callable[[BaseException], str] = class_and_message,
) -> list[str]:
    """Run ``configs``; return the run folders (finished ones included) in input order.

    ``workers``: the pool's processes (default: the cores; Ray schedules one CPU per run by
    itself). With ``backend="serial"`` the runs go one after the other in this process and
    ``workers`` is their torch thread count (default 1). ``explain`` words a failed run's error
    in one line for :class:`SweepFailed` (a module-level function: the pool's processes get it
    pickled, by name).
    """
    check_choice("backend", backend, BACKENDS)
    if workers is not None and workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    todo = plan(configs, results_root)
    failures: dict[str, tuple[str, str]] = {}
    bar = _bar(len(configs), len(configs) - len(todo), progress)
    if backend == "serial":
        for job in todo:
            try:
                _run_job(job, threads=workers or 1)
            except Exception as err:  # noqa: BLE001 - reported together at the end
                failures[job.folder] = (explain(err), traceback.format_exc())
            _tick(bar)
    elif backend == "pool":
        if todo:
            failures = _pool_sweep(todo, min(workers or os.cpu_count() or 1, len(todo)), bar,
                                   explain)
    elif todo:
        failures = _ray_sweep(todo, address, bar, explain)
    if bar is not None:
        bar.close()
    if failures:
        raise SweepFailed(failures)
    return [str(cfg.run_dir(results_root)) for cfg in configs]


def _pool_sweep(todo: list[Job], workers: int, bar, explain: Callable[[BaseException], str]
                ) -> dict[str, tuple[str, str]]:
    """At most ``workers`` runs at a time, each in its own spawned single-thread process.

    Each process reports its outcome through a pipe; one that dies without a word (SIGKILL, out
    of memory) is reported as that run dying, and the pool goes on with the others. On any exit
    of this function (an error, Ctrl-C) the runs still going are killed; they resume from their
    checkpoints next time."""
    ctx = get_context("spawn")
    pending, running, failures = list(todo), {}, {}
    try:
        while pending or running:
            while pending and len(running) < workers:
                job = pending.pop(0)
                receive, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_pool_worker, args=(job, send, os.getpid(), explain),
                                   name=f"rombrl-{Path(job.folder).name}", daemon=True)
                proc.start()
                send.close()
                running[proc.sentinel] = (proc, job, receive)
            for sentinel in wait(list(running)):
                proc, job, receive = running.pop(sentinel)
                outcome = _receive(receive)
                proc.join()
                if outcome != "ok":
                    failures[job.folder] = outcome or (_died(proc.exitcode), "")
                _tick(bar)
    finally:
        for proc, _, receive in running.values():
            proc.kill()
            proc.join()
            receive.close()
    return failures


def _pool_worker(job: Job, send, parent: int, explain: Callable[[BaseException], str]) -> None:
    """A pool process: die with the sweep, run one job, send "ok" or (why, the traceback's
    end)."""
    from tqdm import tqdm

    die_with_parent(parent)
    # tqdm's default lock is a multiprocessing semaphore, registered with the sweep's resource
    # tracker: a worker killed while holding one makes the tracker print "leaked semaphore"
    # warnings on the sweep's stderr. A pool process shares no bar with another: a thread lock.
    tqdm.set_lock(threading.RLock())
    try:
        _run_job(job)
        outcome = "ok"
    except BaseException as err:  # noqa: BLE001 - everything is reported to the sweep
        # both fit the pipe's buffer: the send never blocks
        outcome = (explain(err)[:2000], traceback.format_exc()[-8000:])
    send.send(outcome)
    send.close()


def _receive(receive) -> str | tuple[str, str] | None:
    try:
        return receive.recv() if receive.poll() else None
    except (EOFError, OSError):
        return None
    finally:
        receive.close()


def _died(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        name = signal.Signals(-exitcode).name
        how = f"was killed by {name}" + (" (by a user or the out-of-memory killer)"
                                         if name == "SIGKILL" else "")
    else:
        how = f"exited with code {exitcode} without a result"
    return (f"the run's process {how}; the run died there, and the next sweep resumes it from "
            f"its last checkpoint")


_PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int) -> None:
    """Make this process die when ``parent`` (the sweep) does: the kernel's parent-death signal
    on Linux (``prctl(PR_SET_PDEATHSIG, SIGKILL)``), else a watchdog thread polling the parent."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    except (OSError, AttributeError):  # no prctl (macOS)
        armed = False
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)
    if not armed:
        threading.Thread(target=_watch_parent, args=(parent,), daemon=True).start()


def _watch_parent(parent: int, every: float = 1.0) -> None:
    while os.getppid() == parent:
        time.sleep(every)
    os._exit(1)


class RayUnavailable(RuntimeError):
    """The Ray cluster named by ``address`` cannot be reached or refuses this client."""


TOKEN_HELP = ("Ray clusters authenticate clients with a shared token (Ray >= 2.52; on by default "
              "since 2.61): set RAY_AUTH_TOKEN to the token the head node was started with, or "
              "copy it (`ray get-auth-token` on the head) to ~/.ray/auth_token, or point "
              "RAY_AUTH_TOKEN_PATH at a file holding it")


def connect_ray(address: str | None, timeout: float = 5.0) -> None:
    """``ray.init`` on the cluster at ``address`` ("HOST:PORT", "auto", or None: start a local
    one), failing fast with :class:`RayUnavailable` and what to do, instead of Ray's retry loop
    (minutes) on a wrong address or its raw authentication error."""
    import ray

    if ray.is_initialized():
        return
    host, sep, port = (address or "").rpartition(":")
    if address not in (None, "auto") and sep and port.isdigit() and "://" not in address:
        try:
            socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout).close()
        except OSError as err:
            raise RayUnavailable(
                f"no Ray cluster answers at {address} ({err.strerror or err}); start one with "
                f"`ray start --head --port={port}` (see README, 'Sweeps on a Ray cluster') or "
                f"fix --address") from None
    auth_error = getattr(getattr(ray, "exceptions", None), "AuthenticationError", ())
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    except auth_error as err:
        first = str(err).split(". ")[0]
        raise RayUnavailable(f"the Ray cluster at {address} refused this client ({first}). "
                             f"{TOKEN_HELP}.") from None
    except ConnectionError as err:
        raise RayUnavailable(f"cannot connect to the Ray cluster at {address}: {err}") from None


def _ray_sweep(todo: list[Job], address: str | None, bar, explain: Callable[[BaseException], str]
               ) -> dict[str, tuple[str, str]]:
    """One Ray task (1 CPU) per run; ``address=None`` starts or joins a local cluster."""
    import ray

    connect_ray(address)
    remote = ray.remote(num_cpus=1, max_retries=0)(_run_job)
    pending = {remote.remote(job): job for job in todo}
    failures: dict[str, tuple[str, str]] = {}
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        job = pending.pop(ready[0])
        try:
            ray.get(ready[0])
        except Exception as err:  # noqa: BLE001 - ray wraps the worker's exception
            failures[job.folder] = (explain(getattr(err, "cause", None) or err), str(err))
        _tick(bar)
    return failures


def _bar(total: int, initial: int, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, unit="run", desc="sweep")


def _tick(bar) -> None:
    if bar is not None:
        bar.update(1)
