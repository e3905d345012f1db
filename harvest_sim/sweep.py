"""Many seeds of one scenario: local worker processes or a Dask cluster, resumable, pooled stats.

:func:`run_sweep` runs one episode per seed. Locally every episode gets a fresh process of a
:class:`concurrent.futures.ProcessPoolExecutor` (``spawn`` start method, one task per child: one
PyBullet client per process, nothing inherited from the parent's physics or BLAS state; OpenMP and
BLAS pools limited to one thread so that N workers use N cores). With a scheduler address the same
task function runs on an existing ``dask.distributed`` cluster; both paths call the same episode
function with the same arguments, so they give the same per-seed results.

Robustness:

* an exception inside an episode is caught in the worker and recorded with its message and
  traceback; a worker process that dies (segfault, ``os._exit``, OOM kill) breaks the local pool,
  and the seeds that were running are then re-run one per fresh single-process pool, which pins
  the crash on its seed (recorded as ``worker_died``) while the innocent ones finish;
* every finished episode's ``report.json`` is written to ``DIR/episodes/seed-N/`` as soon as it
  arrives (atomically), so an interrupted sweep keeps it; a later sweep with the same ``DIR``
  skips the seeds whose report has a final outcome and whose listed outputs (``outputs``:
  timeseries, plots; ``video``) are all there, and logs how many it skipped;
* the local workers end with the sweep: Ctrl-C or SIGTERM stops them, and on Linux each one
  asks the kernel for SIGKILL when its parent dies (``PR_SET_PDEATHSIG``), so even a sweep
  killed with SIGKILL leaves no orphans running;
* one sweep at a time writes into a ``DIR``: it holds an exclusive ``flock`` on ``DIR/.lock``
  (released by the kernel however the sweep ends), and a second one is refused.

Outputs of a sweep directory ``DIR``: ``summary.json`` (schema ``harvest-sim/sweep/1``, pooled
success rates with 95 % Wilson intervals, failure counts, localization-error and cycle-time
distributions, safety margins, wall time, episodes per hour), ``episodes.csv`` (one row per episode
and bunch) and ``plots/`` (histograms and success per seed).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import ctypes
import errno
import fcntl
import io
import json
import logging
import math
import multiprocessing
import os
import signal
import socket
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harvest_sim.exceptions import HarvestSimError, ScenarioError
from harvest_sim.report import REPORT_SCHEMA, atomic_write_bytes, write_figure_png, write_json

log = logging.getLogger(__name__)

SWEEP_SCHEMA = "harvest-sim/sweep/1"

#: An episode: (scenario name or path, seed, run directory) -> report dict (harvest-sim/report/1).
#: It must be a module-level function (pickled by reference to reach worker processes).
EpisodeFn = Callable[[str, int, Path], dict]

#: Report outcomes that end an episode; anything else (``running``, ``interrupted``, no file) is
#: run again on resume. ``error`` counts as final unless ``retry_errors`` is asked for.
FINAL_OUTCOMES = ("success", "failed", "error")
#: Outcome label of an episode whose worker process died (recorded by the sweep, not the episode).
WORKER_DIED = "worker_died"
#: Failure label counted for an episode that raised or whose process died (no per-bunch rows).
EPISODE_ERROR = "episode_error"

#: Environment of the worker processes: one thread per BLAS/OpenMP pool (project's choice, so that
#: N workers on N cores do not oversubscribe them).
WORKER_THREAD_ENV = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
}
START_METHODS = ("spawn", "forkserver")
#: Dask address schemes accepted by ``--scheduler`` (distributed's comm back-ends).
DASK_SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")
#: Seconds to wait for the Dask scheduler to answer (project's choice).
DASK_CONNECT_TIMEOUT_S = 10.0
DASK_INSTALL_HINT = "pip install 'harvest-sim[dask]' (or: pip install 'dask[distributed]')"
#: Normal quantile of the two-sided 95 % interval, Φ⁻¹(0.975).
Z_95 = 1.959963984540054
#: Per-bunch columns of episodes.csv, in order (the episode report's row fields).
BUNCH_FIELDS = ("detected", "reachable", "grasped", "cut", "in_box", "cycle_time_s",
                "localization_error_m", "failure")


# ------------------------------------------------------------------------------------------------
# seeds and statistics
# ------------------------------------------------------------------------------------------------
def parse_seeds(spec: str | int | Sequence[int]) -> list[int]:
    """Seeds from ``"A:B"`` (A..B-1), ``"N"``, or a comma list of both (``"0:4,10,12:14"``).

    Raises:
        ScenarioError: one line naming the bad part and what is allowed (negative seeds, empty or
            reversed ranges, repeated seeds, non-integers).
    """
    allowed = "allowed: A:B (seeds A..B-1, A < B), N, or a comma list such as 0:10,15,20"
    if isinstance(spec, (int, np.integer)):
        spec = str(int(spec))
    if not isinstance(spec, str):
        spec = ",".join(str(s) for s in spec)
    seeds: list[int] = []
    if not spec.strip():
        raise ScenarioError(f"--seeds {spec!r}: empty; {allowed}")
    for part in spec.split(","):
        item = part.strip()
        try:
            bounds = [int(x) for x in item.split(":")]
        except ValueError:
            bounds = []
        if len(bounds) not in (1, 2):
            raise ScenarioError(f"--seeds {spec!r}: {item!r} is not a seed or range; {allowed}")
        if len(bounds) == 2 and bounds[1] <= bounds[0]:
            raise ScenarioError(f"--seeds {spec!r}: range {item!r} is empty (B <= A); {allowed}")
        new = list(range(bounds[0], bounds[1])) if len(bounds) == 2 else bounds
        if new[0] < 0:
            raise ScenarioError(f"--seeds {spec!r}: seeds must be >= 0 (got {new[0]}); {allowed}")
        seeds += new
    seen: set[int] = set()
    for s in seeds:
        if s in seen:
            raise ScenarioError(f"--seeds {spec!r}: seed {s} listed twice; {allowed}")
        seen.add(s)
    return seeds


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float] | None:
    """Wilson score interval of a binomial proportion (Wilson, JASA 22:209-212, 1927).

    Returns (low, high) in [0, 1], or None when ``trials`` is 0. Unlike the normal approximation
    it stays inside [0, 1] and is not degenerate at 0 or ``trials`` successes.
    """
    if trials < 0 or successes < 0 or successes > trials:
        raise ValueError(f"need 0 <= successes <= trials, got {successes} of {trials}")
    if trials == 0:
        return None
    n, p = float(trials), successes / trials
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    # at k = 0 (k = n) the low (high) end is exactly 0 (1); avoid the rounding error there
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == trials else min(1.0, centre + half)
    return low, high


def rate(successes: int, trials: int) -> dict[str, Any]:
    """A pooled success rate with its 95 % Wilson interval."""
    ci = wilson_interval(successes, trials)
    return {"value": successes / trials if trials else None, "successes": successes,
            "trials": trials, "ci95": list(ci) if ci else None,
            "ci_method": "Wilson score interval, 95 %"}


def distribution(values: Iterable[float | None]) -> dict[str, Any]:
    """n, mean, min, median, p95 (linear interpolation), max of the finite values (None if none)."""
    arr = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if arr.size == 0:
        return {"n": 0, "mean": None, "min": None, "median": None, "p95": None, "max": None}
    return {"n": int(arr.size), "mean": float(arr.mean()), "min": float(arr.min()),
            "median": float(np.median(arr)), "p95": float(np.percentile(arr, 95)),
            "max": float(arr.max())}


# ------------------------------------------------------------------------------------------------
# the episode function and the task that runs in a worker
# ------------------------------------------------------------------------------------------------
def default_episode(scenario: str, seed: int, out_dir: Path, *, plots: bool = False) -> dict:
    """The real harvesting episode without video or progress bar; returns its report.
    ``plots``: also draw the episode's ``plots/`` (off: about 3 s of a 15-20 s episode;
    timeseries.npz keeps the data)."""
    from harvest_sim.api import run_episode

    _, report = run_episode(scenario, seed, Path(out_dir), video=False, progress=False,
                            plots=plots)
    return report


#: prctl option that asks for a signal when the parent dies (linux/prctl.h).
PR_SET_PDEATHSIG = 1
#: Lock file of a sweep directory (held with flock while a sweep writes into it).
LOCK_NAME = ".lock"


def end_with_parent(parent_pid: int | None = None) -> bool:
    """Ask the kernel to SIGKILL this process when its parent dies (Linux; elsewhere a no-op).

    With ``parent_pid``, a parent that already died before the request (this process was
    re-parented) ends this process now. Returns whether the request was made.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) != 0:
            log.debug("prctl(PR_SET_PDEATHSIG) failed: errno %d", ctypes.get_errno())
            return False
    except (OSError, AttributeError):
        return False
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)  # the sweep is gone already: nothing will collect this worker's result
    return True


def _init_worker(parent_pid: int | None) -> None:
    """Initializer of the local pool's processes: die with the sweep, one thread per pool."""
    end_with_parent(parent_pid)
    limit_worker_threads()


def limit_worker_threads() -> None:
    """Set the one-thread environment (and, when threadpoolctl is present, the loaded pools)."""
    os.environ.update(WORKER_THREAD_ENV)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return
    threadpool_limits(1)


def episode_task(episode: EpisodeFn, scenario: str, seed: int, out_dir: str) -> dict:
    """Run one episode in a worker; never raises for what the episode does.

    Returns a record: ``seed``, ``outcome``, ``error``, ``wall_time_s`` [s], ``host``, ``pid`` and
    ``report`` (the episode's report, or a minimal error report when it raised).
    """
    limit_worker_threads()
    run_dir = Path(out_dir)
    t0 = time.perf_counter()
    try:
        with _episode_log(run_dir):
            report = episode(scenario, seed, run_dir)
        if not isinstance(report, dict):
            raise HarvestSimError(f"episode returned {type(report).__name__}; allowed: a report "
                                  "dict")
    except Exception as exc:  # the sweep records it and goes on
        report = _error_report(run_dir, scenario, seed, f"{type(exc).__name__}: {exc}",
                               traceback.format_exc(limit=12))
    return {"seed": int(seed), "outcome": report.get("outcome"), "error": report.get("error"),
            "wall_time_s": time.perf_counter() - t0, "host": socket.gethostname(),
            "pid": os.getpid(), "report": report}


@contextlib.contextmanager
def _episode_log(run_dir: Path) -> Iterator[None]:
    """Send the episode's log records (WARNING and up) to ``run_dir/episode.log``.

    Without a handler, a spawned worker would print them on the sweep's terminal, through the
    progress bar.
    """
    run_dir.mkdir(parents=True, exist_ok=True)
    handler = logging.FileHandler(run_dir / "episode.log", encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    handler.setLevel(logging.WARNING)
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        handler.close()


def _error_report(run_dir: Path, scenario: str, seed: int, error: str,
                  trace: str | None, outcome: str = "error") -> dict:
    """The episode's own report.json when it left one (it says more), marked as an error."""
    report: dict[str, Any] = {}
    path = run_dir / "report.json"
    with contextlib.suppress(OSError, ValueError):
        loaded = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(loaded, dict):
            report = loaded
    report.setdefault("schema", REPORT_SCHEMA)
    report.setdefault("kind", "run")
    report.setdefault("scenario_name", Path(scenario).stem)
    report["seed"] = int(seed)
    report["outcome"] = outcome if outcome != WORKER_DIED else "error"
    report["error"] = error
    if trace:
        report["traceback"] = trace
    if outcome == WORKER_DIED:
        report["worker_died"] = True
    return report


def _crash_record(scenario: str, seed: int, out_dir: Path, why: str) -> dict:
    report = _error_report(out_dir, scenario, seed, why, None, outcome=WORKER_DIED)
    return {"seed": int(seed), "outcome": "error", "error": why, "wall_time_s": None,
            "host": None, "pid": None, "report": report}


# ------------------------------------------------------------------------------------------------
# executors: each yields one record per seed as episodes finish
# ------------------------------------------------------------------------------------------------
@contextlib.contextmanager
def _thread_env() -> Iterator[None]:
    """Give spawned children the one-thread environment (they read it before importing numpy)."""
    saved = {k: os.environ.get(k) for k in WORKER_THREAD_ENV}
    os.environ.update(WORKER_THREAD_ENV)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _new_pool(workers: int, start_method: str, fresh: bool = True) -> cf.ProcessPoolExecutor:
    # a spawned worker's parent is this process; a forkserver's is the fork server (which
    # itself ends with this process), so only the spawned ones can check who their parent is
    parent = os.getpid() if start_method == "spawn" else None
    kwargs: dict[str, Any] = {"mp_context": multiprocessing.get_context(start_method),
                              "initializer": _init_worker, "initargs": (parent,)}
    if fresh and sys.version_info >= (3, 11):
        kwargs["max_tasks_per_child"] = 1  # a fresh process (and PyBullet client) per episode
    return cf.ProcessPoolExecutor(max_workers=workers, **kwargs)


def _kill_pool(pool: cf.ProcessPoolExecutor) -> None:
    """Stop the children now (an interrupted sweep must not wait for running episodes)."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    # terminate first: the pool then sees itself broken and its manager thread ends, so the
    # join below is quick (shutting down first races with the re-spawn of a finished child)
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    pool.shutdown(wait=True, cancel_futures=True)


@dataclass(frozen=True)
class Job:
    """One episode to run: ``key`` names it in the records (a seed for a sweep; a (cell, seed)
    pair for an envelope), ``scenario`` is the name or YAML path the episode loads."""

    key: Any
    scenario: str
    seed: int
    run_dir: Path


def seed_jobs(scenario: str, seeds: Sequence[int], run_dir: Callable[[int], Path]) -> list[Job]:
    """The jobs of a sweep: one per seed, keyed by the seed."""
    return [Job(int(s), str(scenario), int(s), Path(run_dir(s))) for s in seeds]


def run_local(episode: EpisodeFn, scenario: str, seeds: Sequence[int],
              run_dir: Callable[[int], Path], workers: int, start_method: str = "spawn",
              fresh_process: bool = True) -> Iterator[dict]:
    """Run the seeds on ``workers`` local processes; yield each record as it finishes
    (:func:`run_jobs_local` with one job per seed)."""
    yield from run_jobs_local(episode, seed_jobs(scenario, seeds, run_dir), workers,
                              start_method, fresh_process)


def run_jobs_local(episode: EpisodeFn, jobs: Sequence[Job], workers: int,
                   start_method: str = "spawn", fresh_process: bool = True) -> Iterator[dict]:
    """Run the jobs on ``workers`` local processes; yield each record (with ``key``) as it
    finishes.

    ``fresh_process``: one new process per episode (Python >= 3.11), else each worker process
    runs episodes one after the other (every episode still opens and closes its own client).

    At most ``workers`` episodes are in flight, so when a child dies only those are suspects: they
    are re-run alone, each in a fresh one-process pool, and the one that kills its pool again is
    recorded as ``worker_died``.
    """
    if start_method not in START_METHODS:
        raise HarvestSimError(f"start method {start_method!r}; allowed: {', '.join(START_METHODS)}")
    queue = list(jobs)
    with _thread_env():
        while queue:
            pool = _new_pool(workers, start_method, fresh_process)
            inflight: dict[cf.Future, Job] = {}
            suspects: list[Job] = []
            broken = False
            try:
                while queue or inflight:
                    while queue and len(inflight) < workers and not broken:
                        job = queue[0]
                        try:
                            fut = pool.submit(episode_task, episode, job.scenario, job.seed,
                                              str(job.run_dir))
                        except BrokenProcessPool:  # a running child died: drain, then isolate
                            broken = True
                            break
                        inflight[fut] = queue.pop(0)
                    if not inflight:
                        break
                    done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
                    for fut in done:
                        job = inflight.pop(fut)
                        try:
                            record = fut.result()
                        except BrokenProcessPool:
                            suspects.append(job)
                            broken = True
                            continue
                        except Exception as exc:  # pickling of the task or its result
                            record = _crash_record(job.scenario, job.seed, job.run_dir,
                                                   f"{type(exc).__name__}: {exc}")
                        yield {**record, "key": job.key}
            except BaseException:
                _kill_pool(pool)
                raise
            pool.shutdown(wait=True)
            if suspects:
                log.warning("a worker process died; re-running %s one at a time",
                            ", ".join(str(j.key) for j in suspects))
                for job in suspects:
                    yield from _run_isolated(episode, job, start_method)


def _run_isolated(episode: EpisodeFn, job: Job, start_method: str) -> Iterator[dict]:
    pool = _new_pool(1, start_method)
    try:
        fut = pool.submit(episode_task, episode, job.scenario, job.seed, str(job.run_dir))
        try:
            record = fut.result()
        except BrokenProcessPool:
            record = _crash_record(job.scenario, job.seed, job.run_dir,
                                   "worker process died while running this episode (crash, "
                                   "signal or out of memory)")
        except Exception as exc:
            record = _crash_record(job.scenario, job.seed, job.run_dir,
                                   f"{type(exc).__name__}: {exc}")
    except BaseException:
        _kill_pool(pool)
        raise
    pool.shutdown(wait=True)
    yield {**record, "key": job.key}


def check_scheduler_address(address: str) -> str:
    """Validate ``--scheduler`` (``tcp://HOST:PORT`` and the other distributed schemes)."""
    scheme, sep, rest = address.partition("://")
    if not sep or scheme not in DASK_SCHEMES or not rest:
        raise ScenarioError(f"--scheduler {address!r}: not a Dask scheduler address; allowed: "
                            f"tcp://HOST:PORT (schemes: {', '.join(DASK_SCHEMES)})")
    return address


def _dask_client(address: str) -> tuple[Any, Callable]:
    """(client, as_completed) of dask.distributed, with clear errors."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError as exc:
        raise HarvestSimError(f"--scheduler needs dask.distributed, which is not installed; "
                              f"install it with: {DASK_INSTALL_HINT}") from exc
    try:
        return Client(address, timeout=DASK_CONNECT_TIMEOUT_S), as_completed
    except (OSError, TimeoutError) as exc:
        raise HarvestSimError(f"--scheduler {address}: cannot connect to the Dask scheduler "
                              f"({type(exc).__name__}: {exc})") from exc


def run_dask(episode: EpisodeFn, scenario: str, seeds: Sequence[int],
             run_dir: Callable[[int], Path], address: str) -> Iterator[dict]:
    """Run the seeds on the Dask cluster at ``address`` (:func:`run_jobs_dask`)."""
    yield from run_jobs_dask(episode, seed_jobs(scenario, seeds, run_dir), address)


def run_jobs_dask(episode: EpisodeFn, jobs: Sequence[Job], address: str) -> Iterator[dict]:
    """Run the jobs on the Dask cluster at ``address``; yield each record (with ``key``) as it
    finishes.

    Workers should run one thread each (``dask worker --nthreads 1``): PyBullet is not meant for
    several clients in one process at once. A task whose worker dies is retried by the scheduler
    and, after ``distributed.scheduler.allowed-failures`` deaths, recorded as ``worker_died``.
    """
    client, as_completed = _dask_client(check_scheduler_address(address))
    try:
        info = client.scheduler_info()
        threaded = [w for w, d in info.get("workers", {}).items() if d.get("nthreads", 1) > 1]
        if threaded:
            log.warning("%d Dask worker(s) run several threads (e.g. %s); episodes in one process "
                        "share it: start workers with --nthreads 1", len(threaded), threaded[0])
        token = uuid.uuid4().hex[:8]
        futures = {}
        for i, job in enumerate(jobs):
            fut = client.submit(episode_task, episode, job.scenario, int(job.seed),
                                str(job.run_dir),
                                key=f"harvest-sim-episode-{i}-seed{job.seed}-{token}", pure=False)
            futures[fut] = job
        try:
            for fut in as_completed(list(futures)):
                job = futures[fut]
                try:
                    record = fut.result()
                except Exception as exc:  # KilledWorker, cancelled, (un)pickling
                    died = type(exc).__name__ == "KilledWorker"
                    why = ("worker process died while running this episode (KilledWorker)"
                           if died else f"{type(exc).__name__}: {exc}")
                    record = _crash_record(job.scenario, job.seed, job.run_dir, why)
                yield {**record, "key": job.key}
        except BaseException:
            client.cancel(list(futures))
            raise
    finally:
        client.close()


# ------------------------------------------------------------------------------------------------
# the sweep
# ------------------------------------------------------------------------------------------------
@dataclass
class SweepResult:
    """What :func:`run_sweep` did. ``records`` are per seed, in the order of ``seeds``."""

    out_dir: Path
    seeds: list[int]
    records: dict[int, dict]
    skipped: list[int]
    summary: dict[str, Any]
    files: dict[str, Path] = field(default_factory=dict)


def episode_dir(out_dir: Path, seed: int) -> Path:
    """Run directory of one seed inside a sweep directory."""
    return Path(out_dir) / "episodes" / f"seed-{int(seed)}"


def missing_outputs(run_dir: Path, report: dict) -> list[str]:
    """Files a finished episode's report lists (``outputs``: timeseries.npz, plots; ``video``)
    that are not in ``run_dir``; a report whose outputs could not be written counts them as
    missing (``outputs_error``)."""
    listed = report.get("outputs")
    names = [str(n) for n in listed] if isinstance(listed, list) else []
    if isinstance(report.get("video"), str):
        names.append(report["video"])
    missing = [n for n in names if not (Path(run_dir) / n).is_file()]
    if report.get("outputs_error"):
        missing.append(f"outputs ({report['outputs_error']})")
    return missing


def load_finished(out_dir: Path, seeds: Sequence[int], retry_errors: bool = False) -> dict:
    """Reports of the seeds that already finished in ``out_dir`` (for resume): a final outcome
    and every output the report lists (:func:`missing_outputs`) on disk."""
    final = tuple(o for o in FINAL_OUTCOMES if o != "error" or not retry_errors)
    done = {}
    for seed in seeds:
        run_dir = episode_dir(out_dir, seed)
        try:
            report = json.loads((run_dir / "report.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if not isinstance(report, dict) or report.get("outcome") not in final:
            continue
        missing = missing_outputs(run_dir, report)
        if missing:
            log.warning("resume: seed %d is run again: its %s missing", seed,
                        ", ".join(missing[:3]) + (" ..." if len(missing) > 3 else "") +
                        (" is" if len(missing) == 1 else " are"))
            continue
        done[int(seed)] = {"seed": int(seed), "outcome": report.get("outcome"),
                           "error": report.get("error"), "report": report,
                           "wall_time_s": (report.get("sweep") or {}).get("wall_time_s"),
                           "resumed": True}
    return done


@contextlib.contextmanager
def lock_out_dir(out_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on the sweep directory while inside (creates the directory).

    Raises:
        ScenarioError: another sweep holds it (one line, with that sweep's pid), or the
            directory cannot be made or written.
    """
    out_dir = Path(out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(out_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0),
                     0o666)
    except OSError as exc:
        raise ScenarioError(f"--out {out_dir}: cannot write there ({exc.strerror}); allowed: a "
                            "directory you can write to") from exc
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "?"
            raise ScenarioError(f"--out {out_dir}: another sweep (pid {holder}) is writing "
                                "into it; allowed: wait until it ends, or another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        yield
    finally:
        os.close(fd)  # releases the lock (the kernel does so too if the process is killed)


def _check_same_scenario(out_dir: Path, scenario_name: str) -> None:
    path = Path(out_dir) / "summary.json"
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    if isinstance(old, dict) and old.get("scenario") not in (None, scenario_name):
        raise ScenarioError(f"--out {out_dir}: holds a sweep of scenario {old['scenario']!r}, not "
                            f"{scenario_name!r}; allowed: a new directory or the same scenario")


def run_sweep(
    scenario: str,
    seeds: Sequence[int],
    out_dir: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    episode: EpisodeFn | None = None,
    scenario_name: str | None = None,
    retry_errors: bool = False,
    progress: bool = True,
    plots: bool = True,
    start_method: str = "spawn",
    fresh_process: bool = True,
    detector: str | None = None,
    detector_from: str = "scenario",
) -> SweepResult:
    """Run one episode per seed and write the sweep directory.

    Args:
        scenario: scenario name or YAML path, passed as is to every episode.
        seeds: the seeds (see :func:`parse_seeds`).
        out_dir: sweep directory (created; reused to resume).
        workers: local processes (default ``os.cpu_count()``); ignored with ``scheduler``.
        scheduler: Dask scheduler address (``tcp://HOST:PORT``) to run on a cluster instead.
        episode: the episode function (default :func:`default_episode`); a module-level function.
        scenario_name: name recorded in the summary (default: the file stem of ``scenario``).
        retry_errors: on resume, also re-run the seeds whose report says ``error``.
        progress: tqdm bar on stderr.
        plots: write ``plots/``.
        start_method: ``"spawn"`` or ``"forkserver"`` for the local pool.
        fresh_process: a new local process for every episode (default), else one per worker.
        detector: the ``perception.detector`` spec the episodes run, recorded in the summary
            (``detector``; None: not known to the caller); ``detector_from``: where it came from
            (``scenario`` or ``--detector``). The summary also counts the detectors the episode
            reports name (``detectors_reported``).

    Ctrl-C (and SIGTERM, which the CLI turns into :class:`KeyboardInterrupt`) stops the
    workers, writes the summary of what finished (``"status": "interrupted"``) and re-raises;
    any other error leaves ``"status": "error"``. The directory is locked meanwhile
    (:func:`lock_out_dir`): a second sweep into it raises :class:`ScenarioError`.
    """
    episode = episode or default_episode
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ScenarioError("--seeds: no seeds to run; allowed: at least one seed")
    if scheduler is not None:
        check_scheduler_address(scheduler)
    workers = int(workers or os.cpu_count() or 1)
    if workers < 1:
        raise ScenarioError(f"--workers {workers}: allowed: 1 or more")
    out_dir = Path(out_dir)
    name = scenario_name or Path(str(scenario)).stem
    with lock_out_dir(out_dir):
        return _run_locked(scenario, seeds, out_dir, name, episode, workers, scheduler,
                           retry_errors, progress, plots, start_method, fresh_process,
                           {"spec": detector, "from": detector_from})


def _run_locked(scenario: str, seeds: list[int], out_dir: Path, name: str, episode: EpisodeFn,
                workers: int, scheduler: str | None, retry_errors: bool, progress: bool,
                plots: bool, start_method: str, fresh_process: bool,
                detector: dict | None = None) -> SweepResult:
    """:func:`run_sweep` once it holds the directory's lock."""
    _check_same_scenario(out_dir, name)
    records = load_finished(out_dir, seeds, retry_errors)
    skipped = [s for s in seeds if s in records]
    todo = [s for s in seeds if s not in records]
    if skipped:
        log.warning("resume: %d of %d seeds already finished in %s (%s); running %d", len(skipped),
                    len(seeds), out_dir, _seed_text(skipped), len(todo))
    executor = ({"kind": "dask", "scheduler": scheduler} if scheduler else
                {"kind": "local", "workers": min(workers, max(1, len(todo))),
                 "start_method": start_method, "fresh_process_per_episode":
                 fresh_process and sys.version_info >= (3, 11)})
    meta = {"scenario": name, "scenario_ref": str(scenario), "seeds": seeds, "executor": executor,
            "detector": detector or {"spec": None, "from": "scenario"}, "resumed_seeds": skipped}
    write_json(out_dir / "summary.json", {"schema": SWEEP_SCHEMA, "status": "running", **meta})
    t0 = time.perf_counter()
    status = "complete"
    bar = _progress_bar(len(todo), progress)
    stream = None
    try:
        if scheduler:
            stream = run_dask(episode, scenario, todo, lambda s: episode_dir(out_dir, s),
                              scheduler)
        else:
            stream = run_local(episode, scenario, todo, lambda s: episode_dir(out_dir, s),
                               executor["workers"], start_method, fresh_process)
        for record in stream:
            _store(out_dir, record)
            records[record["seed"]] = record
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(_postfix(records))
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except BaseException:
        status = "error"  # e.g. the scheduler could not be reached
        raise
    finally:
        from harvest_sim.commands.signals import shield

        shield()  # a SIGTERM now must not cut the summary short (under the CLI's handler)
        if stream is not None:
            stream.close()  # stops the workers now if the loop ended early
        if bar is not None:
            bar.close()
        wall = time.perf_counter() - t0
        ordered = {s: records[s] for s in seeds if s in records}
        summary = summarize(ordered, seeds, wall_time_s=wall, ran=len(ordered) - len(skipped))
        summary = {"schema": SWEEP_SCHEMA, "status": status, **meta, **summary}
        files = write_outputs(out_dir, ordered, summary, plots=plots)
        summary["files"] = {k: str(v.relative_to(out_dir)) for k, v in files.items()}
        write_json(out_dir / "summary.json", summary)
    return SweepResult(out_dir, seeds, ordered, skipped, summary, files)


def _seed_text(seeds: Sequence[int], limit: int = 8) -> str:
    text = ", ".join(map(str, seeds[:limit]))
    return text + (f", … ({len(seeds) - limit} more)" if len(seeds) > limit else "")


def _progress_bar(total: int, enabled: bool) -> Any:
    if not enabled or total == 0 or sys.stderr is None:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="sweep", unit="episode", file=sys.stderr, dynamic_ncols=True)


def _postfix(records: dict[int, dict]) -> str:
    outcomes = [r.get("outcome") for r in records.values()]
    return " ".join(f"{o}={outcomes.count(o)}" for o in FINAL_OUTCOMES if o in outcomes)


def _store(out_dir: Path, record: dict) -> None:
    """Write the seed's report.json now (the episode's own, plus where and how long it ran)."""
    report = dict(record["report"])
    report["sweep"] = {"wall_time_s": record.get("wall_time_s"), "host": record.get("host"),
                       "pid": record.get("pid")}
    write_json(episode_dir(out_dir, record["seed"]) / "report.json", report)
    record["report"] = report


# ------------------------------------------------------------------------------------------------
# summary, CSV, plots
# ------------------------------------------------------------------------------------------------
def bunch_rows(report: dict) -> list[dict]:
    """The per-bunch rows of an episode report (empty when the episode produced none)."""
    rows = report.get("bunches")
    return [r for r in rows if isinstance(r, dict)] if isinstance(rows, list) else []


def episode_result(report: dict) -> dict:
    """What must be equal between two runs of the same seed: outcome and the per-bunch rows."""
    return {"outcome": report.get("outcome"),
            "bunches": [{k: row.get(k) for k in ("id", *BUNCH_FIELDS)}
                        for row in bunch_rows(report)]}


def _violations(safety: dict) -> int:
    if isinstance(safety.get("violations_count"), (int, float)):
        return int(safety["violations_count"])
    v = safety.get("violations")
    if isinstance(v, dict):
        return int(sum(x for x in v.values() if isinstance(x, (int, float))))
    return int(v) if isinstance(v, (int, float)) else 0


#: Episode summary counts pooled over a sweep (harvest_sim.harvest.evaluation).
CANDIDATE_COUNTS = ("candidates", "false_positives", "false_positive_attempts",
                    "false_positive_time_s", "grasp_attempts", "wrong_bunch_cuts", "dropped",
                    "knocked", "refused_detections")


def _candidate_totals(records) -> dict[str, Any]:
    """The candidates' counts of every episode added up, with grasp attempts per success."""
    totals: dict[str, float] = dict.fromkeys(CANDIDATE_COUNTS, 0)
    in_box = 0
    for rec in records:
        summ = rec["report"].get("summary")
        if not isinstance(summ, dict):
            continue
        in_box += int(summ.get("in_box") or 0)
        for key in CANDIDATE_COUNTS:
            value = summ.get(key)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                totals[key] += value
    totals["grasp_attempts_per_success"] = totals["grasp_attempts"] / in_box if in_box else None
    return totals


def summarize(records: dict[int, dict], seeds: Sequence[int], *, wall_time_s: float,
              ran: int) -> dict[str, Any]:
    """Pooled statistics over the finished episodes (bunches pooled across episodes)."""
    rows = [(seed, row) for seed, rec in records.items() for row in bunch_rows(rec["report"])]
    n_all = len(rows)
    in_box = sum(bool(r.get("in_box")) for _, r in rows)
    # the denominator of success_rate_reachable: bunches whose TRUE cut point is reachable (the
    # evaluator's IK check), whatever perception saw (as in the episode)
    reach = [r for _, r in rows if r.get("reachable")]
    failures: dict[str, int] = {}
    for _, r in rows:
        if r.get("failure"):
            failures[str(r["failure"])] = failures.get(str(r["failure"]), 0) + 1
    errors = []
    outcomes: dict[str, int] = {}
    for seed, rec in records.items():
        outcome = str(rec.get("outcome"))
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
        if outcome == "error":
            kind = WORKER_DIED if rec["report"].get("worker_died") else EPISODE_ERROR
            failures[kind] = failures.get(kind, 0) + 1
            errors.append({"seed": seed, "kind": kind, "error": rec.get("error")})
    margins: dict[str, float] = {}
    maxima: dict[str, float] = {}
    violations, with_violations = 0, 0
    rtf, rtf_cpu = [], []
    for rec in records.values():
        report = rec["report"]
        safety = report.get("safety") if isinstance(report.get("safety"), dict) else {}
        for key, value in safety.items():
            if not isinstance(value, (int, float)) or isinstance(value, bool) \
                    or not math.isfinite(value):
                continue
            if key.startswith("min_"):
                margins[key] = min(margins.get(key, math.inf), float(value))
            elif key.startswith("max_"):
                maxima[key] = max(maxima.get(key, -math.inf), float(value))
        v = _violations(safety)
        violations += v
        with_violations += v > 0
        summ = report.get("summary") if isinstance(report.get("summary"), dict) else {}
        rtf.append(summ.get("real_time_factor"))
        rtf_cpu.append(summ.get("real_time_factor_cpu"))
    walls = [rec.get("wall_time_s") for rec in records.values() if not rec.get("resumed")]
    detectors: dict[str, int] = {}
    for rec in records.values():
        det = rec["report"].get("detector")
        src = str(det.get("source")) if isinstance(det, dict) else "none (no detector stats)"
        detectors[src] = detectors.get(src, 0) + 1
    per_seed = []
    for seed, rec in records.items():
        brs = bunch_rows(rec["report"])
        per_seed.append({"seed": seed, "outcome": rec.get("outcome"), "bunches": len(brs),
                         "in_box": sum(bool(r.get("in_box")) for r in brs),
                         "reachable": sum(bool(r.get("reachable")) for r in brs),
                         "resumed": bool(rec.get("resumed")), "error": rec.get("error")})
    return {
        "episodes": {"requested": len(seeds), "finished": len(records), "run": ran,
                     "resumed": sum(bool(r.get("resumed")) for r in records.values()),
                     "missing": [s for s in seeds if s not in records], "outcomes": outcomes},
        "bunches": {"total": n_all, "reachable": len(reach), "in_box": in_box},
        "candidates": _candidate_totals(records.values()),
        "success_rate_all": rate(in_box, n_all),
        "success_rate_reachable": rate(sum(bool(r.get("in_box")) for r in reach), len(reach)),
        "failures": dict(sorted(failures.items())),
        "episode_errors": errors,
        "detectors_reported": dict(sorted(detectors.items())),
        "localization_error_m": distribution(r.get("localization_error_m") for _, r in rows),
        "cycle_time_s": distribution(r.get("cycle_time_s") for _, r in rows if r.get("in_box")),
        "cycle_time_attempted_s": distribution(r.get("cycle_time_s") for _, r in rows),
        "cycle_time_note": "simulated time per bunch [s]: cycle_time_s over the bunches that "
                           "ended in the box, cycle_time_attempted_s over every attempted bunch",
        "safety": {"violations_total": violations, "episodes_with_violations": with_violations,
                   "minimum": margins, "maximum": maxima},
        "real_time_factor": distribution(rtf),
        "real_time_factor_cpu": distribution(rtf_cpu),
        "wall_time_s": wall_time_s,
        "episode_wall_time_s": distribution(walls),
        "episodes_per_hour": ran / wall_time_s * 3600.0 if ran and wall_time_s > 0 else None,
        "per_seed": per_seed,
        "controller": _controller_totals(records.values()),
        **_row_totals(records),
    }


def _controller_totals(records: Iterable[dict]) -> dict[str, Any]:
    """The HQP's step quality pooled over the episodes (issue 16, item 4): steps whose ζ skipped a
    level (a level's QP failed and the step kept the levels above it), by level, their share of
    all steps sent to the robot, and the largest change of ζ between two ticks."""
    steps, by_level = 0, {}
    step_abs, step_norm = [], []
    for rec in records:
        ctl = rec["report"].get("controller")
        if not isinstance(ctl, dict):
            continue
        steps += int(ctl.get("hqp_steps") or 0)
        for level, n in (ctl.get("hqp_level_failures") or {}).items():
            by_level[level] = by_level.get(level, 0) + int(n)
        step_abs.append(ctl.get("zeta_step_max_abs"))
        step_norm.append(ctl.get("zeta_step_max_norm"))
    failed = sum(by_level.values())
    return {"hqp_steps": steps, "level_failure_steps": failed,
            "level_failure_share": failed / steps if steps else None,
            "level_failures": by_level,
            "zeta_step_max_abs": distribution(step_abs),
            "zeta_step_max_norm": distribution(step_norm),
            "note": "level_failure_share: steps with a failed HQP level / steps sent to the "
                    "robot; zeta_step_max_*: per episode, the largest |Δζ| between two ticks "
                    "(max over joints [rad/s or m/s] and the norm)"}


def _row_totals(records: dict[int, dict]) -> dict[str, Any]:
    """A whole row's grower numbers pooled over the episodes (issue 17): bunches, kg and metres
    of row per hour of robot time (sums over sums), time shares weighted by time, what was left
    on the vine and why, how the rows ended, the worker's closest approach and freeze times."""
    rows = [(rec["report"]["row"], rec["report"]) for rec in records.values()
            if isinstance(rec.get("report", {}).get("row"), dict)]
    if not rows:
        return {}
    grower = [r["grower"] for r, _ in rows]
    hours = sum(g["robot_time_h"] for g in grower)
    in_box = sum(sum(bool(b.get("in_box")) for b in bunch_rows(rep)) for _, rep in rows)
    shares: dict[str, float] = {}
    for g in grower:
        for k, v in g["time_share"].items():
            shares[k] = shares.get(k, 0.0) + v * g["robot_time_h"] / hours
    reasons: dict[str, int] = {}
    for g in grower:
        for k, v in g["left_on_vine_reasons"].items():
            reasons[k] = reasons.get(k, 0) + v
    ended: dict[str, int] = {}
    for r, _ in rows:
        ended[str(r.get("ended"))] = ended.get(str(r.get("ended")), 0) + 1
    workers = [r["worker"] for r, _ in rows if r.get("worker")]
    approach = [w["closest_approach_m"] for w in workers if w.get("closest_approach_m") is not None]
    n_bunches = sum(len(bunch_rows(rep)) for _, rep in rows)
    left = sum(sum(not b.get("in_box") and not b.get("cut") for b in bunch_rows(rep))
               for _, rep in rows)
    return {"row": {
        "episodes": len(rows),
        "robot_time_h": hours,
        "bunches_per_h": in_box / hours if hours else None,
        "kg_per_h": sum(g["kg_in_crate"] for g in grower) / hours if hours else None,
        "row_m_per_h": sum(g["row_covered_m"] for g in grower) / hours if hours else None,
        "bunches_per_h_by_seed": distribution(g["bunches_per_h"] for g in grower),
        "time_share": shares,
        "left_on_vine_share": left / n_bunches if n_bunches else None,
        "not_in_crate_share": (n_bunches - in_box) / n_bunches if n_bunches else None,
        "left_on_vine_reasons": dict(sorted(reasons.items())),
        "ended": ended,
        "worker": {"episodes": len(workers),
                   "closest_approach_m": min(approach) if approach else None,
                   "frozen_s": distribution(w.get("frozen_s") for w in workers),
                   "stopped_s": distribution(w.get("stopped_s") for w in workers),
                   "arm_moving_inside_stop_distance_ticks": sum(
                       w.get("violations_arm_moving_inside_stop_distance_ticks", 0)
                       for w in workers)},
    }}


def write_outputs(out_dir: Path, records: dict[int, dict], summary: dict,
                  plots: bool = True) -> dict[str, Path]:
    """episodes.csv and the plots; returns their paths by name. Episodes of the Set-Based CLIK
    add ``summary["set_based_activity"]`` and ``plots/set_based_active.png``
    (:mod:`harvest_sim.set_activity`, the seed's Fig. 11 over the sweep)."""
    files = {"episodes_csv": write_csv(out_dir / "episodes.csv", records)}
    if plots and records:
        try:
            files.update(write_plots(out_dir / "plots", records, summary))
        except Exception as exc:  # plots are a convenience; the numbers are already written
            log.warning("sweep plots failed: %s: %s", type(exc).__name__, exc)
    if records:
        from harvest_sim.set_activity import sweep_set_based

        try:
            stats, path = sweep_set_based(out_dir, list(records), summary.get("scenario", ""),
                                          figure=plots)
        except Exception as exc:  # as the plots: the episodes' numbers are already written
            log.warning("sweep set-based activity failed: %s: %s", type(exc).__name__, exc)
            stats, path = None, None
        if stats is not None:
            summary["set_based_activity"] = stats
        if path is not None:
            files["set_based_active_png"] = path
    return files


def write_csv(path: Path, records: dict[int, dict]) -> Path:
    """One row per episode and bunch (an episode without bunch rows gets one row)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(["seed", "outcome", "error", "bunch", *BUNCH_FIELDS])
    for seed, rec in records.items():
        rows = bunch_rows(rec["report"])
        error = rec.get("error") or ""
        if not rows:
            writer.writerow([seed, rec.get("outcome"), error, "", *[""] * len(BUNCH_FIELDS)])
        for row in rows:
            writer.writerow([seed, rec.get("outcome"), error, row.get("id", ""),
                             *["" if row.get(k) is None else row.get(k) for k in BUNCH_FIELDS]])
    atomic_write_bytes(Path(path), buf.getvalue().encode("utf-8"))
    return Path(path)


def write_plots(plot_dir: Path, records: dict[int, dict], summary: dict) -> dict[str, Path]:
    """Histograms of the localization error and the cycle time, success per seed (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def save(fig: Any, name: str) -> Path:
        path = Path(plot_dir) / name
        fig.tight_layout()
        return write_figure_png(fig, path, dpi=110)

    rows = [row for rec in records.values() for row in bunch_rows(rec["report"])]
    out = {}
    err_mm = [1000.0 * r["localization_error_m"] for r in rows
              if isinstance(r.get("localization_error_m"), (int, float))]
    cycles = [r["cycle_time_s"] for r in rows
              if r.get("in_box") and isinstance(r.get("cycle_time_s"), (int, float))]
    for key, values, label, stats, scale in (
        ("localization_error", err_mm, "peduncle localization error [mm]",
         summary["localization_error_m"], 1000.0),
        ("cycle_time", cycles, "cycle time per harvested bunch (simulated) [s]",
         summary["cycle_time_s"], 1.0),
    ):
        fig, ax = plt.subplots(figsize=(6.0, 3.6))
        if values:
            ax.hist(values, bins=min(30, max(5, len(values) // 2)), color="tab:blue")
            for stat, style in (("median", "-"), ("p95", "--")):
                ax.axvline(stats[stat] * scale, color="tab:red", linestyle=style,
                           label=f"{stat} {stats[stat] * scale:.3g}")
            ax.legend()
        else:
            ax.text(0.5, 0.5, "no values", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(label)
        ax.set_ylabel("bunches")
        ax.set_title(f"{summary['scenario']}: {len(records)} episodes")
        out[f"{key}_png"] = save(fig, f"{key}.png")
    fig, ax = plt.subplots(figsize=(max(6.0, 0.25 * len(records)), 3.6))
    seeds = [row["seed"] for row in summary["per_seed"]]
    frac = [row["in_box"] / row["bunches"] if row["bunches"] else 0.0
            for row in summary["per_seed"]]
    colors = ["tab:gray" if row["outcome"] == "error" else "tab:green"
              for row in summary["per_seed"]]
    ax.bar([str(s) for s in seeds], frac, color=colors)
    overall = summary["success_rate_all"]
    if overall["value"] is not None:
        ax.axhline(overall["value"], color="tab:red", linestyle="--",
                   label=f"pooled {overall['value']:.2f}")
        ax.legend()
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("seed (gray: episode error)")
    ax.set_ylabel("bunches in the box / all bunches")
    ax.tick_params(axis="x", labelrotation=90 if len(seeds) > 20 else 0)
    ax.set_title("success per seed")
    out["success_per_seed_png"] = save(fig, "success_per_seed.png")
    return out


def format_table(summary: dict) -> str:
    """A short plain-text table of a sweep summary (for the terminal)."""

    def pct(r: dict) -> str:
        if r["value"] is None:
            return "n/a"
        lo, hi = r["ci95"]
        return (f"{100 * r['value']:.1f} % ({r['successes']}/{r['trials']}; "
                f"95 % CI {100 * lo:.1f}-{100 * hi:.1f} %)")

    def dist(d: dict, scale: float, unit: str) -> str:
        if not d["n"]:
            return "n/a"
        return (f"median {d['median'] * scale:.3g} {unit}, p95 {d['p95'] * scale:.3g} {unit}, "
                f"max {d['max'] * scale:.3g} {unit} (n={d['n']})")

    ep = summary["episodes"]
    eph = summary["episodes_per_hour"]
    margins = summary["safety"]["minimum"]
    det = summary.get("detector") or {}
    lines = [
        ("scenario", f"{summary['scenario']} ({summary['status']})"),
        ("detector", f"{det.get('spec') or 'as in the scenario'} (from {det.get('from')})"),
        ("episodes", f"{ep['finished']}/{ep['requested']} finished ({ep['run']} run, "
                     f"{ep['resumed']} resumed); " +
         ", ".join(f"{k} {v}" for k, v in sorted(ep["outcomes"].items()))),
        ("success (all bunches)", pct(summary["success_rate_all"])),
        ("success (reachable)", pct(summary["success_rate_reachable"])),
        ("failures", ", ".join(f"{k} {v}" for k, v in summary["failures"].items()) or "none"),
        ("localization error", dist(summary["localization_error_m"], 1000.0, "mm")),
        ("cycle time", dist(summary["cycle_time_s"], 1.0, "s")),
        ("safety violations", f"{summary['safety']['violations_total']} "
                              f"({summary['safety']['episodes_with_violations']} episodes)"),
        ("minimum margins", ", ".join(f"{k} {v:.3g}" for k, v in margins.items()) or "n/a"),
        ("HQP level failures", _level_line(summary.get("controller") or {})),
        ("real-time factor", _rtf_line(summary)),
        ("wall time", f"{summary['wall_time_s']:.1f} s" +
         (f", {eph:.1f} episodes/hour" if eph else "")),
    ]
    width = max(len(k) for k, _ in lines)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in lines)


def _level_line(ctl: dict) -> str:
    """Steps with a failed HQP level (share of all steps) and the largest |Δζ| per tick."""
    if not ctl.get("hqp_steps"):
        return "n/a"
    top = (ctl.get("zeta_step_max_abs") or {}).get("max")
    return (f"{ctl['level_failure_steps']}/{ctl['hqp_steps']} steps "
            f"({100.0 * ctl['level_failure_share']:.3f} %)"
            + (f"; largest |Δζ| per tick {top:.3g}" if top is not None else ""))


def _rtf_line(summary: dict) -> str:
    """Median and range of the episodes' real-time factors, by wall and by CPU time."""
    parts = []
    for key, label in (("real_time_factor", "wall"), ("real_time_factor_cpu", "CPU")):
        d = summary.get(key) or {}
        if d.get("n"):
            parts.append(f"{label}: median {d['median']:.2f} ({d['min']:.2f}-{d['max']:.2f})")
    return "; ".join(parts) or "n/a"
