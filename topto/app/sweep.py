"""``topto sweep``: many ``topto plan`` runs from one TOML file, on a process pool or a Dask cluster.

A sweep file names axes, whose product gives the cases, and options fixed for all::

    [axes]                       # each a list; any PlanConfig field (topto plan's options)
    path = ["line", "cosine", "cell/paths/"]   # a folder: every .csv and .json in it
    learner = ["topto-sarsa-plus", "topto-sarsa"]
    update = ["transition", "paper"]          # old name: marking
    seed = [0, 1, 2]
    grid = ["350x500"]

    [fixed]                      # the same for every case
    plant = "mujoco"
    max_interactions = 50

    [[case]]                     # and/or explicit cases (over [fixed])
    path = "line"
    learner = "dp"

Each case is an ordinary run directory ``DIR/cases/<id>/`` (what ``topto plan --out``
writes) with ``case.json`` (its axis values, status, error and figures), and
``DIR/results.csv`` is the tidy table of all cases, one row each. Running the same
sweep again resumes it: finished cases are kept, the others continue from their last
complete run (durable runs). Results do not depend on the executor: every case is seeded.

On the local pool, ``case_timeout`` (``--case-timeout``) bounds each case's wall time: a case
still running after it has its worker killed (a new one takes its place), is recorded as
failed ("timeout after N s") and is run again, from its last complete run, by the next
sweep. Cases in this process (``--workers 0``) and on Dask cannot be stopped safely: the
option is refused there.
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import itertools
import json
import math
import os
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Callable

from topto.core.checks import check_number
from topto.core.errors import ConfigError, Interrupted, ToptoError, first_line, parse_toml, read_text
from topto.core.files import atomic_write, write_json

__all__ = ["Sweep", "load_sweep", "run_sweep", "run_case", "check_case_timeout", "RESULT_COLUMNS", "read_results",
           "figures_by_case"]

SWEEP_FILE = "sweep.json"
RESULTS_FILE = "results.csv"
CASE_FILE = "case.json"
#: Final statuses of a case that ran to its end (any other status is run again).
FINISHED = ("violation-free", "max-interactions")
#: Figures of each case in results.csv, after its axis values.
RESULT_COLUMNS = ("status", "error", "T_step1", "T_final", "T_over_step1", "runs", "violations",
                  "marked_states", "T_over_oracle", "learn_s", "first_success_s", "relearn_s", "plant_s", "wall_s")
#: Columns that are wall-clock times: they differ between runs by nature.
TIMING_COLUMNS = ("learn_s", "first_success_s", "relearn_s", "plant_s", "wall_s")


@dataclass
class Sweep:
    """The cases of a sweep file: ``cases[k]`` are PlanConfig keyword arguments."""

    file: str
    axes: list[str]
    cases: list[dict] = field(default_factory=list)

    def case_id(self, case: dict) -> str:
        """A readable, stable folder name: the axis values, then a digest of the whole case."""
        parts = []
        for key in self.axes:
            value = case.get(key)
            if key == "grid" and value is not None:
                value = "x".join(map(str, value))
            text = os.path.splitext(os.path.basename(str(value)))[0] if key == "path" else str(value)
            parts.append("".join(c if c.isalnum() or c in "-." else "-" for c in text)[:24])
        digest = hashlib.sha1(json.dumps(case, sort_keys=True, default=str).encode()).hexdigest()[:8]
        return "_".join(parts + [digest])


def _entry(file: str, where: str, message: str) -> ConfigError:
    return ConfigError(f"{file}: {where}: {message}")


#: Most cases a sweep runs unless told otherwise (``--max-cases``): a few axes multiply fast.
DEFAULT_MAX_CASES = 1000
#: What one case's run directory takes on disk, at least [MB] (CSV files, checkpoints; more with many runs).
CASE_MB = 1.0


def load_sweep(file: str, registry=None, *, max_cases: int = DEFAULT_MAX_CASES) -> Sweep:
    """Read and check a sweep file; every entry is checked before anything runs.

    Raises:
        ConfigError: one line naming the file, the entry and what is wrong with it.
    """
    from topto.app.options import ALIASES
    from topto.app.plan import PlanConfig

    text = read_text(file, "sweep file", ConfigError)
    doc = parse_toml(text, file)
    unknown = sorted(set(doc) - {"axes", "fixed", "case"})
    if unknown:
        raise ConfigError(f"{file}: unknown table {unknown[0]!r} (a sweep has [axes], [fixed] and [[case]])")
    # Old names (marking) are kept as written: the case ids of a sweep started by topto 0.1.0 stay.
    fields = ({f.name for f in dataclasses.fields(PlanConfig)} | set(ALIASES)) - {"out"}
    axes, fixed, explicit = doc.get("axes", {}), doc.get("fixed", {}), doc.get("case", [])
    if not isinstance(axes, dict) or not isinstance(fixed, dict) or not isinstance(explicit, list):
        raise ConfigError(f"{file}: [axes] and [fixed] must be tables, [[case]] an array of tables")
    for table, name in ((axes, "axes"), (fixed, "fixed"), *((c, f"case[{k}]") for k, c in enumerate(explicit))):
        if not isinstance(table, dict):
            raise ConfigError(f"{file}: {name} must be a table")
        for key in table:
            if key.replace("-", "_") not in fields:
                raise _entry(file, f"{name}.{key}",
                             f"not an option of topto plan (options: {', '.join(sorted(fields))})")
    axes = {k.replace("-", "_"): v for k, v in axes.items()}
    fixed = {k.replace("-", "_"): v for k, v in fixed.items()}
    base = os.path.dirname(os.path.abspath(file))
    values = {}
    for key, items in axes.items():
        if not isinstance(items, list) or not items:
            raise _entry(file, f"axes.{key}", "must be a non-empty list")
        if key == "path":
            items = _expand_paths(file, base, items)
        values[key] = items
    count = (math.prod(len(v) for v in values.values()) if values else 0) + len(explicit)
    if count > max_cases:
        shape = " × ".join([f"{len(v)} {k}" for k, v in values.items()] + ([f"+ {len(explicit)} [[case]]"]
                                                                              if explicit else []))
        raise ConfigError(f"{file}: {count} cases ({shape}), at least {count * CASE_MB / 1e3:.3g} GB of run "
                          f"directories: more than --max-cases {max_cases}; raise it if that is meant")
    cases = [dict(zip(values, combo, strict=False)) for combo in itertools.product(*values.values())] if values else []
    cases = [{**fixed, **c} for c in cases]
    explicit = [{k.replace("-", "_"): v for k, v in c.items()} for c in explicit]
    cases += [{**fixed, **c} for c in explicit]
    if not cases:
        raise ConfigError(f"{file}: no case: give [axes] lists or [[case]] tables")
    both = sorted(set(values) & set(fixed))
    if both:
        raise _entry(file, f"fixed.{both[0]}", "is also an axis: keep it in one of them")
    sweep = Sweep(file=os.path.abspath(file), axes=sorted({*values, *(k for c in explicit for k in c)}))
    for k, case in enumerate(cases):
        sweep.cases.append(_check_case(file, base, k, case, registry))
    ids = [sweep.case_id(c) for c in sweep.cases]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"{file}: two cases are the same (an axis value repeated?)")
    return sweep


def _expand_paths(file: str, base: str, items: list) -> list:
    """A folder in the path axis stands for the waypoint files in it."""
    out = []
    for k, item in enumerate(items):
        if not isinstance(item, str):
            raise _entry(file, f"axes.path[{k}]", f"must be a path name or file, got {item!r}")
        folder = item if os.path.isabs(item) else os.path.join(base, item)
        if os.path.isdir(folder):
            found = sorted(os.path.join(folder, n) for n in os.listdir(folder)
                           if n.lower().endswith((".csv", ".json")))
            if not found:
                raise _entry(file, f"axes.path[{k}]", f"folder {item} holds no .csv or .json waypoint file")
            out += found
        else:
            out.append(item)
    return out


def _check_case(file: str, base: str, k: int, case: dict, registry) -> dict:
    """One case's values resolved and checked, as PlanConfig keyword arguments."""
    from topto.app.config import FILE_KEYS, check_plan_fields, names_a_file
    from topto.app.plan import PlanConfig, preflight
    from topto.core.problem import parse_grid
    from topto.plants.mismatch import load_profile
    from topto.plugins import get_registry

    reg = registry or get_registry()
    where = f"case {k + 1}"
    case = dict(case)
    if isinstance(case.get("grid"), str):
        try:
            case["grid"] = parse_grid(case["grid"])
        except ToptoError as exc:
            raise _entry(file, f"{where} grid", str(exc)) from None
    if isinstance(case.get("grid"), list):
        case["grid"] = tuple(case["grid"])
    for key in FILE_KEYS:
        value = case.get(key)
        if names_a_file(value):
            resolved = value if os.path.isabs(value) else os.path.join(base, value)
            if not os.path.isfile(resolved):
                raise _entry(file, f"{where} {key}", f"no such file: {value}")
            case[key] = resolved
    try:
        check_plan_fields({k_: v for k_, v in case.items() if k_ != "grid"}, f"{where}")
        name = case.get("robot")
        if isinstance(name, str) and not os.path.isfile(name):
            reg.get("robot", name)
        if isinstance(case.get("mismatch"), str):
            load_profile(case["mismatch"])
        # Everything topto plan checks before it starts: names, options, numbers, grid size.
        preflight(PlanConfig(**case), reg)
    except ToptoError as exc:
        raise _entry(file, where, first_line(exc)) from None
    return case


# Running -----------------------------------------------------------------------------------
def run_case(case: dict, out: str) -> dict:
    """Run (or resume) one case into ``out`` and return its row; never raises for a failed case.

    Top level and picklable: it is what a pool or Dask worker runs.
    """
    from topto.app.plan import PlanConfig, plan, resume_config

    t0 = time.perf_counter()
    done = _finished_row(out)
    if done is not None:
        return done
    row = {"status": "failed", "error": None}
    try:
        if os.path.isfile(os.path.join(out, "plan.json")):
            result = plan(resume_config(out), resume=True)
        else:
            result = plan(PlanConfig(**case, out=out))
        row.update(_figures(result.summary))
    except (Interrupted, KeyboardInterrupt):
        raise                      # Ctrl-C or kill stops the sweep, not just this case
    except ToptoError as exc:
        row["error"] = first_line(exc)
        row.update(_figures_so_far(out))
    except Exception as exc:  # noqa: BLE001 — a case's bug must not stop the sweep
        row["error"] = f"{type(exc).__name__}: {first_line(exc)}"
    row["wall_s"] = time.perf_counter() - t0
    write_json(os.path.join(out, CASE_FILE), row)
    return row


def _lost_case(out: str, error: str, wall_s: float | None = None) -> dict:
    """The row of a case whose worker was killed (timeout) or died: failed, with the figures of
    its complete runs, written to its ``case.json`` as run_case writes a failed case's."""
    row: dict = {"status": "failed", "error": error, **_figures_so_far(out)}
    row["wall_s"] = wall_s
    try:
        write_json(os.path.join(out, CASE_FILE), row)
    except OSError:                   # the row still reaches results.csv
        pass
    return row


def _figures_so_far(out: str) -> dict:
    """The figures of a failed case's complete runs, from its ``summary.json`` (none if unreadable)."""
    summary = _read_json(os.path.join(out, "summary.json"))
    if not isinstance(summary, dict):
        return {}
    try:
        return {k: v for k, v in _figures(summary).items() if k != "status"}
    except (AttributeError, TypeError):    # a summary of another shape: the error alone
        return {}


def _finished_row(out: str) -> dict | None:
    row = _read_json(os.path.join(out, CASE_FILE))
    return row if row and row.get("status") in FINISHED else None


def _read_json(file: str):
    try:
        with open(file, encoding="utf-8") as fh:
            return json.load(fh)
    except (OSError, ValueError, RecursionError):
        return None


def _figures(summary: dict) -> dict:
    final = summary.get("final") or {}
    step1 = summary.get("step1") or {}
    runs = summary.get("interactions") or []
    return {
        "status": final.get("status", "failed"),
        "T_step1": step1.get("T"),
        "T_final": final.get("T"),
        "T_over_step1": final.get("T_over_step1"),
        "runs": final.get("interactions", len(runs)),
        "violations": final.get("violations"),
        "marked_states": final.get("marked_states"),
        "T_over_oracle": final.get("T_over_oracle"),
        "learn_s": step1.get("learn_s"),
        "first_success_s": step1.get("first_success_s"),
        "relearn_s": final.get("relearn_s"),
        "plant_s": final.get("plant_s"),
    }


def prepare_out(out: str) -> None:
    """Create ``out/cases``; one line when it cannot be."""
    try:
        os.makedirs(os.path.join(out, "cases"), exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"cannot create the sweep folder {out}: {exc.strerror or exc}") from None


def check_case_timeout(case_timeout, workers: int = 1, scheduler: str | None = None) -> float | None:
    """``--case-timeout`` checked: a number of seconds > 0 on the local pool, None for none.

    Raises:
        ConfigError: one line: not a finite number > 0, or asked of ``--workers 0`` or Dask,
            where a running case cannot be stopped.
    """
    if case_timeout is None:
        return None
    seconds = float(check_number(case_timeout, "--case-timeout", 0, lo_open=True, unit="s"))
    if scheduler is not None:
        raise ConfigError("--case-timeout works on the local pool only: Dask cannot stop a running case "
                          "(drop --scheduler or --case-timeout)")
    if workers == 0:
        raise ConfigError("--case-timeout needs worker processes (--workers 1 or more): "
                          "a case running in this process cannot be stopped")
    return seconds


def run_sweep(sweep: Sweep, out: str, *, workers: int = 1, scheduler: str | None = None,
              on_update: Callable[[dict], None] | None = None, case_timeout: float | None = None) -> list[dict]:
    """Run every case not finished yet; write ``results.csv``; return the rows in case order.

    Args:
        workers: Local processes (0: one after another in this process).
        scheduler: Address of a Dask scheduler (``tcp://127.0.0.1:8786``): run there instead.
        on_update: ``on_update({"done", "running", "failed", "total"})`` as cases start and end.
        case_timeout: Seconds a case may run on the local pool (None: no limit); one running
            longer is killed and recorded as failed ("timeout after N s"). Refused with
            ``workers=0`` and with a scheduler (see :func:`check_case_timeout`).
    """
    check_number(workers, "--workers", 0, 256, integer=True)
    case_timeout = check_case_timeout(case_timeout, workers, scheduler)
    prepare_out(out)
    _record_sweep(sweep, out)
    folders = [os.path.join(os.path.abspath(out), "cases", sweep.case_id(c)) for c in sweep.cases]
    rows: list[dict | None] = [_finished_row(f) for f in folders]
    todo = [k for k, r in enumerate(rows) if r is None]
    count = {"total": len(rows), "done": len(rows) - len(todo), "failed": 0, "running": 0}
    update = on_update or (lambda c: None)
    update(dict(count))

    def finished(k: int, row: dict) -> None:
        rows[k] = row
        count["running"] = max(count["running"] - 1, 0)
        count["done" if row.get("status") in FINISHED else "failed"] += 1
        update(dict(count))
        _write_results(sweep, out, rows)

    if scheduler is not None:
        _run_dask(sweep, folders, todo, scheduler, count, update, finished)
    elif workers == 0:
        for k in todo:
            count["running"] = 1
            update(dict(count))
            finished(k, run_case(sweep.cases[k], folders[k]))
    else:
        _run_pool(sweep, folders, todo, workers, count, update, finished, case_timeout)
    _write_results(sweep, out, rows)
    return rows


@dataclass
class _Worker:
    """One pool process and the end of its pipe; ``case``: the index of the case it runs."""

    process: Any
    conn: Any
    ready: bool = False
    case: int | None = None
    started: float = 0.0


def _run_pool(sweep, folders, todo, workers, count, update, finished, case_timeout=None) -> None:
    """The local pool: at most ``workers`` processes, each running one case at a time.

    Our own pool rather than ProcessPoolExecutor's: a case past ``case_timeout`` is stopped by
    killing its worker, and a worker that is killed or dies fails its own case only (a new
    worker takes the next one), where the executor's pool breaks and fails every queued case.
    """
    import multiprocessing
    from multiprocessing.connection import wait

    # spawn: a fresh interpreter per worker, as on a cluster (no state forked from this one).
    # Workers ignore Ctrl-C and die with the sweep's process (see _worker_start).
    context = multiprocessing.get_context("spawn")
    queue = deque(todo)
    pool: list[_Worker] = []

    def spawn() -> _Worker:
        ours, theirs = context.Pipe()
        process = context.Process(target=_worker_main, args=(theirs, os.getpid()), name="topto-sweep-worker")
        process.start()
        theirs.close()
        return _Worker(process, ours)

    def retire(worker: _Worker, kill: bool = False) -> None:
        pool.remove(worker)
        if not kill:                  # told to stop: it exits, unless a thread a case left holds it
            worker.process.join(10)
        worker.process.kill()         # (a no-op on a process that has ended)
        worker.process.join()
        worker.conn.close()

    def stop_idle() -> None:
        for worker in [w for w in pool if w.ready and w.case is None]:
            try:
                worker.conn.send(None)            # nothing left for it: it exits
            except OSError:                       # it died: retire() reaps it
                pass
            retire(worker)

    def lost(worker: _Worker, error: str) -> None:
        k = worker.case
        retire(worker, kill=True)
        if k is not None:
            finished(k, _lost_case(folders[k], error, time.monotonic() - worker.started))

    try:
        while queue or any(w.case is not None for w in pool):
            busy = sum(w.case is not None for w in pool)
            while len(pool) < min(workers, busy + len(queue)):
                pool.append(spawn())
            started = False
            for worker in pool:
                if worker.ready and worker.case is None and queue:
                    k = queue.popleft()
                    worker.conn.send((sweep.cases[k], folders[k]))
                    worker.case, worker.started = k, time.monotonic()
                    count["running"] += 1
                    started = True
            if started:
                update(dict(count))
            if not queue:
                stop_idle()
            deadlines = [w.started + case_timeout for w in pool if w.case is not None and case_timeout]
            # (at most an hour at a time: select() refuses a timeout of years)
            wait_s = min(max(0.0, min(deadlines) - time.monotonic()), 3600.0) if deadlines else None
            wait([w.conn for w in pool] + [w.process.sentinel for w in pool], wait_s)
            for worker in list(pool):
                ended = False
                if worker.conn.poll():
                    try:
                        kind, value = worker.conn.recv()
                    except (EOFError, OSError):       # its end of the pipe closed: it ended
                        ended = True
                    else:
                        if kind == "ready":
                            worker.ready = True
                        else:
                            k, worker.case = worker.case, None
                            finished(k, value if kind == "row" else
                                     {"status": "failed", "error": f"worker failed: {value}"})
                        continue
                if ended or not worker.process.is_alive():
                    worker.process.join()
                    code = worker.process.exitcode
                    if not worker.ready:
                        raise ToptoError(f"a sweep worker ended as it started (exit code {code})")
                    lost(worker, f"worker failed: its process ended (exit code {code})")
                elif (worker.case is not None and case_timeout
                      and time.monotonic() - worker.started >= case_timeout):
                    lost(worker, f"timeout after {case_timeout:.10g} s")
        stop_idle()
    except BaseException:
        # Ctrl-C or kill: no new case starts, the running ones stop (their complete runs are
        # on disk; a rerun resumes them).
        for worker in pool:
            worker.process.terminate()
        for worker in pool:
            worker.process.join(5)
            if worker.process.is_alive():
                worker.process.kill()
                worker.process.join()
        raise
    finally:
        for worker in list(pool):         # none left but after an error
            retire(worker, kill=True)


def _worker_main(conn, parent: int) -> None:
    """A pool worker: after its imports it says it is ready, then runs the cases it is sent
    (``(case, out)``; None: stop) and answers each with ``("row", row)`` or ``("error", text)``."""
    _worker_start(parent)
    import topto.app.plan  # noqa: F401 — what every case imports: not on a case's clock

    conn.send(("ready", None))
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):           # the sweep's process is gone
            return
        if task is None:
            return
        try:
            answer = ("row", run_case(*task))
        except BaseException as exc:  # noqa: BLE001 — reported as this case's failure
            answer = ("error", f"{type(exc).__name__}: {first_line(exc)}")
        conn.send(answer)


def _worker_start(parent: int) -> None:
    """A pool worker: it ignores Ctrl-C (the sweep's process decides) and dies with that process,
    so a ``kill -9`` of the sweep leaves no worker running its queued cases."""
    import ctypes
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:     # Linux: the kernel kills this worker when its parent dies (PR_SET_PDEATHSIG = 1)
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:   # the sweep died before the line above took effect
        os._exit(1)


def _run_dask(sweep, folders, todo, scheduler, count, update, finished) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--scheduler needs Dask: pip install 'dask[distributed]'") from None
    try:
        client = Client(scheduler, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {first_line(exc)}") from None
    with client:
        # The key names the case's folder: two sweeps on one scheduler never share a task.
        futures = [client.submit(run_case, sweep.cases[k], folders[k], pure=False,
                                 key=f"topto-case-{hashlib.sha1(folders[k].encode()).hexdigest()[:16]}")
                   for k in todo]
        index = {f.key: k for f, k in zip(futures, todo, strict=False)}
        count["running"] = min(len(todo), sum(client.nthreads().values()) or 1)
        update(dict(count))
        for future in as_completed(futures):
            finished(index[future.key], _result_or_error(future))


def _result_or_error(future) -> dict:
    try:
        return future.result()
    except Exception as exc:  # noqa: BLE001 — a worker that died: the case failed, the others go on
        return {"status": "failed", "error": f"worker failed: {type(exc).__name__}: {first_line(exc)}"}


def _record_sweep(sweep: Sweep, out: str) -> None:
    """``sweep.json``: the cases; a folder holding another sweep is refused."""
    record = {"file": sweep.file, "axes": sweep.axes,
              "cases": [{"id": sweep.case_id(c), **{k: (list(v) if isinstance(v, tuple) else v)
                                                    for k, v in c.items()}} for c in sweep.cases]}
    target = os.path.join(out, SWEEP_FILE)
    old = _read_json(target)
    if old is not None and {c["id"] for c in old.get("cases", [])} - {c["id"] for c in record["cases"]}:
        raise ConfigError(f"{out} holds another sweep (its cases differ from {sweep.file}'s); choose another --out")
    write_json(target, record)


#: Options every row names, axis or not (what a case ran with, its defaults included).
IDENTITY = ("robot", "path", "plant", "learner", "update", "mismatch", "seed")


def _write_results(sweep: Sweep, out: str, rows: list) -> None:
    from topto.app.options import DEFAULT_MISMATCH, canonical_fields
    from topto.app.plan import PlanConfig

    # The values a case runs with when it does not set them (no mismatch given: "default").
    defaults = {**dataclasses.asdict(PlanConfig()), "mismatch": DEFAULT_MISMATCH}
    axes = list(canonical_fields(dict.fromkeys(sweep.axes)))      # a marking axis is the update column
    extra = [k for k in IDENTITY if k not in axes]
    columns = ["case", *axes, *extra, *RESULT_COLUMNS]
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    for case, row in zip(sweep.cases, rows, strict=False):
        if row is None:
            continue
        values = {k: ("x".join(map(str, v)) if isinstance(v, (tuple, list)) else v)
                  for k, v in {**{k: defaults[k] for k in extra}, **canonical_fields(case)}.items()}
        if "path" in values and os.path.isfile(str(values["path"])):
            values["path"] = os.path.basename(values["path"])
        writer.writerow({"case": sweep.case_id(case), **values, **row})
    atomic_write(os.path.join(out, RESULTS_FILE), buf.getvalue())


def read_results(out: str) -> list[dict]:
    """The rows of ``DIR/results.csv`` (numbers as floats, empty cells as None)."""
    text = read_text(os.path.join(out, RESULTS_FILE), "sweep results", ConfigError)
    rows = []
    for raw in csv.DictReader(io.StringIO(text)):
        row = {}
        for k, v in raw.items():
            if v in ("", None):
                row[k] = None
                continue
            try:
                row[k] = float(v) if k not in ("case", "status", "error") else v
            except ValueError:
                row[k] = v
        rows.append(row)
    return rows


def figures_by_case(out: str) -> dict[str, dict]:
    """Each case's row of ``results.csv`` without its wall-clock columns: what must be equal,
    case by case, whichever executor ran the sweep."""
    return {row["case"]: {k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in read_results(out)}
