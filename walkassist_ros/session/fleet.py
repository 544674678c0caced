"""Fleet replay: every (bag, parameter file) pair through :func:`~walkassist_ros.session.replay.replay`, in parallel.

:func:`run_fleet` hands one :class:`PairTask` per pair to a ``concurrent.futures.Executor``:
a process pool on this machine (:func:`process_pool`, the default) or a Dask cluster's
executor (``distributed.Client(address).get_executor()``, :func:`cluster_executor`); the same
top-level, picklable task function (:func:`run_pair`) runs on either. Each task isolates its
DDS traffic: before the replay initialises rclpy it claims a ROS_DOMAIN_ID of its own on its
machine (a lock file per domain in the temporary directory, held for the task; two tasks on
one machine never share a domain) and sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (the
pool's initializer sets it for the worker too). A pair that fails (a corrupt bag, a bad
parameter file) is a :class:`PairResult` with its error; the others still run.

Per pair: the torque commands that differ from the recorded ones (beyond the tolerance, or a
different holding-brake request), the largest difference [N m], the final distance to the goal
[m] (the replayed odom's last position to the last waypoint, when the bag has both), the user's
energy [J] (the integral of F v dt over the replayed odom, as ``walkassist walk`` reports it),
the session's length [s] and the task's wall time [s]. :meth:`FleetResult.write` writes them as
CSV and JSON with a PNG of their distribution per parameter file. docs/bags.md, "Fleet replay".
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import json
import logging
import math
import multiprocessing
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from walkassist_ros.session.fleet_domains import DEFAULT_DOMAINS, claim_domain, default_domains, environment

__all__ = ['SUMMARY_FILES', 'FleetResult', 'PairResult', 'PairTask', 'cluster_executor', 'progress_bar',
           'process_pool', 'run_fleet', 'run_pair']

#: The files :meth:`FleetResult.write` writes.
SUMMARY_FILES: tuple[str, ...] = ('summary.csv', 'summary.json', 'distribution.png')
#: Columns of the summary (CSV order).
COLUMNS: tuple[str, ...] = (
    'index', 'bag', 'params', 'ok', 'error', 'commands', 'commands_differ', 'max_diff_nm', 'odom_max_diff_m',
    'gains_max_diff', 'identical', 'final_error_m', 'user_energy_j', 'session_s', 'wall_s', 'cpu_s', 'domain_id',
    'host', 'pid')
#: Columns that do not depend on where or when a pair ran (compared across executors).
OUTCOME: tuple[str, ...] = (
    'bag', 'params', 'ok', 'error', 'commands', 'commands_differ', 'max_diff_nm', 'odom_max_diff_m',
    'gains_max_diff', 'identical', 'final_error_m', 'user_energy_j', 'session_s')


# -------------------------------------------------------------------------------------------------
# A pair and its result
# -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PairTask:
    """One (bag, parameter file) replay: what a worker needs (picklable)."""

    index: int
    bag: str
    #: A ROS 2 parameter YAML, or None for the parameters the bag recorded.
    params: str | None
    #: The replayed bag's path; None: a temporary one on the worker, removed after the summary.
    out: str | None
    domains: tuple[int, ...] = DEFAULT_DOMAINS
    #: Keyword arguments of replay() (transport, order, tolerance, overwrite).
    options: dict[str, Any] = field(default_factory=dict)
    #: Keep the package's warnings (e.g. the progress monitor's) off the worker's stderr: errors only.
    quiet: bool = True


@dataclass
class PairResult:
    """What one pair's replay gave (a row of the summary); if it failed: ``ok`` False, ``error``, no figures."""

    index: int
    bag: str
    params: str
    ok: bool
    error: str = ''
    #: Recorded torque commands, and those whose replayed value differs (beyond the tolerance, or the hold);
    #: None (as every figure) when the bag recorded none or the pair failed.
    commands: int | None = None
    commands_differ: int | None = None
    #: Largest difference of a matched torque command, N m; of the odom position, m; of the gains, N m s/rad.
    max_diff_nm: float | None = None
    odom_max_diff_m: float | None = None
    gains_max_diff: float | None = None
    #: Every recorded command, position and gain was replayed and matched within the tolerance.
    identical: bool = False
    #: Distance from the replayed odom's last position to the last waypoint (the goal), m.
    final_error_m: float | None = None
    #: The user's work on the walker, integral of F v dt [J] (recorded force, replayed odom speed).
    user_energy_j: float | None = None
    #: Span of the session's log times, s; wall time of the task on its worker, s.
    session_s: float | None = None
    wall_s: float = 0.0
    #: CPU time of the task's process over the task, s (wall_s beyond it: waiting for a core or the disk).
    cpu_s: float = 0.0
    domain_id: int | None = None
    host: str = ''
    pid: int = 0
    out: str | None = None

    def outcome(self) -> tuple[Any, ...]:
        """The columns that do not depend on where or when the pair ran (see OUTCOME)."""
        return tuple(getattr(self, k) for k in OUTCOME)

    def row(self) -> dict[str, Any]:
        """The summary's columns (name -> value)."""
        return {k: getattr(self, k) for k in COLUMNS}


def _label(path: str | None) -> str:
    return path if path is not None else '(recorded)'


def pair_result(task: PairTask, result: Any) -> PairResult:
    """The summary row of a :class:`~walkassist_ros.session.replay.ReplayResult` (its bag read for the goal, energy)."""
    cmd = result.comparison('wheel_torque_cmd')
    odom = result.comparison('odom')
    gains = result.comparison('guidance_status')
    final, energy = _goal_and_energy(result.out, result.t0_ns)
    return PairResult(
        index=task.index, bag=task.bag, params=_label(task.params), ok=True,
        commands=cmd.recorded if cmd else None, commands_differ=cmd.diverged if cmd else None,
        max_diff_nm=cmd.max_diff if cmd else None, odom_max_diff_m=odom.max_diff if odom else None,
        gains_max_diff=gains.max_diff if gains else None, identical=result.identical, final_error_m=final,
        user_energy_j=energy, session_s=result.sim_duration)


def _goal_and_energy(bag: Path, t0_ns: int) -> tuple[float | None, float | None]:
    """(final distance to the goal [m], user energy [J]) of the replayed bag; None where it lacks the data."""
    import numpy as np

    from walkassist_ros.session.series import session_log

    s = session_log(bag, t0_ns=t0_ns)
    log = s.log
    final = None
    if s.pose_source == 'odom' and s.waypoints and len(log['t']):
        gx, gy, _ = s.waypoints[-1]
        final = math.hypot(float(log['x'][-1]) - gx, float(log['y'][-1]) - gy)
    energy = None
    if 'F' in log and len(log['t']) > 1:
        fv = log['F'] * log['v']
        energy = float(np.sum(0.5 * (fv[1:] + fv[:-1]) * np.diff(log['t'])))
    return final, energy


# -------------------------------------------------------------------------------------------------
# DDS isolation
# -------------------------------------------------------------------------------------------------


def _init_worker() -> None:
    """Process-pool initializer: loopback-only discovery for everything the worker starts."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def run_pair(task: PairTask) -> PairResult:
    """Replay one pair on this worker (the executors' task function); a failure is returned, not raised.

    The domain is claimed and the environment set before the replay is imported, so rclpy (and
    the replay's private Context, which reads ROS_DOMAIN_ID when it is created) runs on it.
    """
    import socket

    t0, c0 = time.perf_counter(), time.process_time()
    host, pid = socket.gethostname(), os.getpid()
    domain: int | None = None
    tmp: str | None = None
    logger = logging.getLogger('walkassist_ros')
    level = logger.level
    if task.quiet:
        logger.setLevel(logging.ERROR)
    try:
        with claim_domain(task.domains) as domain, \
                environment({'ROS_DOMAIN_ID': str(domain), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}):
            from walkassist_ros.session.replay import replay

            if task.out is None:
                tmp = tempfile.mkdtemp(prefix='walkassist_fleet_')
            out = task.out if task.out is not None else Path(tmp) / 'replay'
            result = replay(task.bag, task.params, out, quiet=task.quiet, **task.options)
            row = pair_result(task, result)
            row.out = task.out
    except Exception as err:  # a pair's failure is its row; the fleet goes on
        row = PairResult(index=task.index, bag=task.bag, params=_label(task.params), ok=False,
                         error=_error_text(err))
    finally:
        logger.setLevel(level)
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    row.wall_s, row.cpu_s = time.perf_counter() - t0, time.process_time() - c0
    row.domain_id, row.host, row.pid = domain, host, pid
    return row


def _error_text(err: BaseException) -> str:
    return f'{type(err).__name__}: {" ".join(str(err).split())}'


# -------------------------------------------------------------------------------------------------
# Executors
# -------------------------------------------------------------------------------------------------


def process_pool(workers: int | None = None) -> cf.ProcessPoolExecutor:
    """A pool of ``workers`` processes (default: the CPU count), started fresh ('spawn'), loopback-only DDS."""
    return cf.ProcessPoolExecutor(max_workers=workers or os.cpu_count() or 1,
                                  mp_context=multiprocessing.get_context('spawn'), initializer=_init_worker)


@contextlib.contextmanager
def cluster_executor(address: str, timeout: float = 30.0) -> Iterator[cf.Executor]:
    """The executor of the Dask cluster whose scheduler is at ``address`` (e.g. tcp://host:8786)."""
    from walkassist_ros.session.replay.errors import ReplayError

    try:
        from distributed import Client
    except ImportError as err:
        msg = f'a Dask cluster ({address}) needs the distributed package: pip install "distributed>=2024.1"'
        raise ReplayError(msg) from err
    try:
        client = Client(address, timeout=timeout)
    except OSError as err:  # TimeoutError and refused connections are OSErrors
        msg = f'cannot reach the Dask scheduler at {address} within {timeout:g} s: {err}'
        raise ReplayError(msg) from None
    with client:
        yield client.get_executor(pure=False)


# -------------------------------------------------------------------------------------------------
# The fleet
# -------------------------------------------------------------------------------------------------


@dataclass
class FleetResult:
    """Every pair's row (in pair order), the wall time of the whole run [s] and where it ran."""

    rows: list[PairResult]
    wall_s: float
    executor: str

    @property
    def failed(self) -> list[PairResult]:
        """The pairs that failed."""
        return [r for r in self.rows if not r.ok]

    def format(self) -> str:
        """The summary table ``walkassist replay`` prints."""
        def num(v: float | None, f: str) -> str:
            return '-' if v is None else format(v, f)

        bag_w = max([len(Path(r.bag).name) for r in self.rows] + [3])
        par_w = max([len(Path(r.params).name) for r in self.rows] + [6])
        lines = [f'{"bag":<{bag_w}} {"params":<{par_w}} {"cmds differ":>13} {"max diff N m":>12} '
                 f'{"final err m":>11} {"energy J":>9} {"session s":>9} {"wall s":>7}  status']
        for r in self.rows:
            status = 'identical' if r.ok and r.identical else ('ok' if r.ok else f'FAILED {r.error}')
            lines.append(f'{Path(r.bag).name:<{bag_w}} {Path(r.params).name:<{par_w}} '
                         f'{(f"{r.commands_differ}/{r.commands}" if r.commands is not None else "-"):>13} '
                         f'{num(r.max_diff_nm, ".4g"):>12} {num(r.final_error_m, ".3f"):>11} '
                         f'{num(r.user_energy_j, ".2f"):>9} {num(r.session_s, ".2f"):>9} '
                         f'{r.wall_s:>7.2f}  {status}')
        lines.append(f'{len(self.rows)} pairs ({len(self.failed)} failed) in {self.wall_s:.2f} s on {self.executor}')
        return '\n'.join(lines)

    def to_json(self) -> dict[str, Any]:
        """The summary as a JSON object."""
        return {'executor': self.executor, 'wall_s': self.wall_s, 'pairs': len(self.rows),
                'failed': len(self.failed),
                'rows': [{k: _finite(v) for k, v in r.row().items()} for r in self.rows]}

    def write(self, directory: str | os.PathLike[str]) -> list[Path]:
        """Write ``summary.csv``, ``summary.json`` and ``distribution.png`` into ``directory``; return the paths."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        csv_path, json_path, png_path = (d / f for f in SUMMARY_FILES)
        with csv_path.open('w', newline='', encoding='utf-8') as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            for r in self.rows:
                w.writerow({k: '' if v is None else v for k, v in r.row().items()})
        json_path.write_text(json.dumps(self.to_json(), indent=2, allow_nan=False) + '\n', encoding='utf-8')
        plot_distribution(self.rows, png_path)
        return [csv_path, json_path, png_path]


def read_summary_csv(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """The rows of a ``summary.csv`` (column -> text)."""
    with Path(path).open(newline='', encoding='utf-8') as f:
        return list(csv.DictReader(f))


def _agg() -> tuple[Any, Any]:
    """The Figure and Agg canvas classes of matplotlib (no pyplot, no display; as sim/plots.py draws)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as err:
        msg = 'matplotlib is needed for the fleet summary plot: pip install matplotlib'
        raise RuntimeError(msg) from err
    return Figure, FigureCanvasAgg


def _finite(value: Any) -> Any:
    """None for a NaN or infinite float (JSON has neither), the value otherwise."""
    return None if isinstance(value, float) and not math.isfinite(value) else value


def plot_distribution(rows: Sequence[PairResult], path: str | os.PathLike[str]) -> Path:
    """A PNG: per parameter file, box plots over the bags: largest torque difference [N m], commands that differ [%]."""
    figure_cls, canvas_cls = _agg()
    ok = [r for r in rows if r.ok]
    labels = sorted({r.params for r in ok})
    fig = figure_cls(figsize=(10, 4))
    canvas_cls(fig)

    def share(r: PairResult) -> float | None:
        return 100.0 * r.commands_differ / r.commands if r.commands and r.commands_differ is not None else None

    for k, (value, title) in enumerate(((lambda r: r.max_diff_nm, 'largest torque difference [N m]'),
                                        (share, 'torque commands that differ [% of the bag]'))):
        ax = fig.add_subplot(1, 2, k + 1)
        data = [[float(v) for r in ok if r.params == p and (v := value(r)) is not None] for p in labels]
        if data:
            ax.boxplot(data, showfliers=False)
            for j, values in enumerate(data):
                ax.plot([j + 1] * len(values), values, 'o', alpha=0.6)
            ax.set_xticks(range(1, len(labels) + 1), [Path(p).name for p in labels], rotation=15)
        ax.set_title(title)
        ax.set_xlabel('parameter file')
    failed = len(rows) - len(ok)
    fig.suptitle(f'fleet replay: {len(ok)} pairs' + (f' ({failed} failed, not drawn)' if failed else ''))
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    return Path(path)


def fleet_tasks(bags: Sequence[str | os.PathLike[str]], params: Sequence[str | os.PathLike[str] | None] = (None,),
                out_dir: str | os.PathLike[str] | None = None, *, domains: Sequence[int] = DEFAULT_DOMAINS,
                quiet: bool = True, **options: Any) -> list[PairTask]:
    """One task per (bag, parameter file), bag-major, absolute paths; the replayed bags in ``out_dir`` (None: not kept).

    The paths are made absolute here, so that a worker with another working directory (a Dask
    worker) finds the same files.
    """
    params = list(params) or [None]
    tasks = []
    for b in bags:
        for p in params:
            i = len(tasks)
            out = None
            if out_dir is not None:
                stem = Path(b).stem if Path(b).suffix == '.mcap' else Path(b).name
                pstem = Path(p).stem if p is not None else 'recorded'
                out = str(Path(out_dir) / f'{i:04d}_{stem}_{pstem}')
            tasks.append(PairTask(index=i, bag=os.path.abspath(b), params=None if p is None else os.path.abspath(p),
                                  out=None if out is None else os.path.abspath(out),
                                  domains=tuple(domains), options=dict(options), quiet=quiet))
    return tasks


def run_tasks(tasks: Sequence[PairTask], executor: cf.Executor,
              progress: Callable[[int, int, PairResult], None] | None = None) -> list[PairResult]:
    """Run ``tasks`` on ``executor``; every task gives a row (an executor failure too), in task order."""
    futures = {executor.submit(run_pair, t): t for t in tasks}
    rows: dict[int, PairResult] = {}
    try:
        for fut in cf.as_completed(futures):
            task = futures[fut]
            try:
                row = fut.result()
            except Exception as err:  # the worker died, the task could not be sent: still a row
                row = PairResult(index=task.index, bag=task.bag, params=_label(task.params), ok=False,
                                 error=_error_text(err))
            rows[task.index] = row
            if progress is not None:
                progress(len(rows), len(tasks), row)
    except BaseException:  # Ctrl-C: the pairs not started yet are dropped, not waited for
        for fut in futures:
            fut.cancel()
        raise
    return [rows[t.index] for t in tasks]


def run_fleet(bags: Sequence[str | os.PathLike[str]], params: Sequence[str | os.PathLike[str] | None] = (None,),
              *, out_dir: str | os.PathLike[str] | None = None, workers: int | None = None,
              cluster: str | None = None, executor: cf.Executor | None = None,
              domains: Iterable[int] | None = None,
              progress: Callable[[int, int, PairResult], None] | None = None, **options: Any) -> FleetResult:
    """Replay every (bag, parameter file) pair in parallel (see the module doc).

    ``executor``: any concurrent.futures executor; else the Dask cluster at ``cluster``
    (tcp://host:8786), else a process pool of ``workers`` (default: the CPU count).
    ``out_dir``: keep the replayed bags there (the workers must see it); default: not kept.
    ``domains``: the ROS_DOMAIN_IDs the tasks claim from, one per running task and machine
    (default: ``$WALKASSIST_FLEET_DOMAINS``, else 1-101).
    ``options``: replay()'s keyword arguments (transport, order, tolerance, overwrite).
    ``progress(done, total, row)`` after each finished pair.
    """
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    tasks = fleet_tasks(bags, params, out_dir, domains=tuple(domains) if domains is not None else default_domains(),
                        **options)
    t0 = time.perf_counter()
    if executor is not None:
        rows, where = run_tasks(tasks, executor, progress), type(executor).__name__
    elif cluster is not None:
        with cluster_executor(cluster) as ex:
            rows, where = run_tasks(tasks, ex, progress), f'Dask cluster {cluster}'
    else:
        n = workers or os.cpu_count() or 1
        with process_pool(n) as ex:
            rows, where = run_tasks(tasks, ex, progress), f'process pool of {n}'
    return FleetResult(rows=rows, wall_s=time.perf_counter() - t0, executor=where)


def progress_bar(done: int, total: int, width: int = 20) -> str:
    """``[#####...............] 5/20 pairs``: the fleet's progress as plain text."""
    filled = width * done // total if total else width
    return f'[{"#" * filled}{"." * (width - filled)}] {done}/{total} pairs'
