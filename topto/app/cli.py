"""The ``topto`` command line (Typer + rich). Thin: every command calls the Python API."""

from __future__ import annotations

import functools
import inspect
import json
import os
import signal
import sys
from typing import List, Optional

import typer
from rich.console import Console
from rich.table import Table

from topto.app import options
from topto.app.options import OPTIONS, PlanConfig, parse_floats, parse_options  # noqa: F401 (servo-sim, plugins)
from topto.core.errors import ConfigError, Interrupted, MeasurementPending, ToptoError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  rich_markup_mode=None,
                  help="Time-optimal path tracking learnt from measured torques (TOPTO-SARSA).")
# ":x:" in a file name stays text; written to a file or a pipe, a table is not cut at 80 columns.
out = Console(highlight=False, soft_wrap=True, emoji=False, width=None if sys.stdout.isatty() else 1000)
err = Console(stderr=True, highlight=False, soft_wrap=True, emoji=False)


#: Exit status of a run that stopped to wait for a measurement (``--resume`` goes on).
WAITING = 3


def reports_errors(fn):
    """Turn a ToptoError into one line on stderr and exit status 2 (no traceback);
    a plant waiting for a measurement exits with status 3."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except Interrupted as exc:
            err.print(f"topto: {exc}", markup=False)
            raise typer.Exit(130) from None
        except MeasurementPending as exc:
            # Not an error: the plant waits for the user's measurement (exit 3).
            err.print(f"topto: waiting for a measurement: {exc}", markup=False)
            raise typer.Exit(WAITING) from None
        except ToptoError as exc:
            err.print(f"topto: error: {exc}", markup=False)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            err.print("topto: interrupted", markup=False)
            raise typer.Exit(130) from None

    return wrapper


#: ``topto plan``'s options that are not part of the configuration: parameter → (default, flags, help, metavar).
PLAN_COMMAND_OPTIONS = {
    "config_file": (None, ("--config",), "TOML file of these options (the command line wins).", "FILE"),
    "limits_file": (None, ("--limits",), "Joint limits per joint name: MoveIt's joint_limits.yaml or a TOML "
                                         "(--vel-limit, --acc-limit, --torque-limit win).", "FILE"),
    "as_json": (False, ("--json",), "Print the summary as JSON on stdout.", None),
    "figures": (True, ("--figures/--no-figures",), "Write the run's figures (PNG), report.html and motion.html "
                                                   "(the 3-D motion, about 6 MB) into its directory.", None),
    "resume": (None, ("--resume",), "Run directory of an earlier plan to continue, with its own configuration "
                                    "(e.g. once a replay plant's measurement is there).", "DIR"),
}
_CLI_TYPES = {"integer": Optional[int], "number": Optional[float], "table": List[str]}


def plan_parameters() -> list[inspect.Parameter]:
    """The parameters of ``topto plan``: one per :class:`PlanConfig` field, from its
    :class:`~topto.app.options.Option`, then the command's own."""
    params = []
    for name, spec in OPTIONS.items():
        flags = (options.flag(name), *("--" + a.replace("_", "-") for a in spec.aliases))
        kind = options.KINDS[spec.kind]
        table = spec.kind == "table"
        # None (or no item) means "not given": the --config file or the default then applies.
        typer_option = typer.Option([] if table else None, *flags, help=options.help_text(name),
                                    metavar=spec.metavar or kind.metavar, show_default=False)
        params.append(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=typer_option,
                                        annotation=_CLI_TYPES.get(spec.kind, Optional[str])))
    for name, (default, flags, text, metavar) in PLAN_COMMAND_OPTIONS.items():
        annotation = bool if isinstance(default, bool) else Optional[str]
        params.append(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=annotation,
                                        default=typer.Option(default, *flags, help=text, metavar=metavar,
                                                             show_default=False)))
    return params


@reports_errors
def plan(**given):
    """Learn the kinematic time-optimal trajectory (step 1), then run it on the plant,
    mark the states where measured torques exceed the limits and relearn until a run
    has no violation (step 2)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from topto.app.config import load_config
    from topto.app.plan import plan as run_plan
    from topto.app.plan import resume_config

    config_file, limits_file, as_json, figures, resume = (given.pop(k) for k in PLAN_COMMAND_OPTIONS)
    if config_file is not None and not config_file.strip():
        raise ConfigError("--config needs a file name")
    given = {k: v for k, v in given.items() if v is not None and v != []}
    if resume is not None:
        extra = (sorted(options.flag(k) for k in given) + (["--config"] if config_file else [])
                 + (["--limits"] if limits_file is not None else []))
        if extra:
            raise ConfigError(f"--resume continues a run with its own configuration: drop {', '.join(extra)}")
        config = resume_config(resume)
    else:
        fields = load_config(config_file) if config_file else {}
        for name, value in given.items():
            value = options.from_cli(name, value)
            # Tables add to the file's; everything else replaces it.
            fields[name] = {**fields.get(name, {}), **value} if OPTIONS[name].kind == "table" else value
        if limits_file is not None:
            # Read here, into plain lists: plan.json records the numbers and --resume needs no file.
            from topto.app.limits_file import resolve_limits_file

            fields.update(resolve_limits_file(limits_file, fields, skip=given))
        config = PlanConfig(**fields)
    log = err if as_json else out       # --json keeps stdout for the JSON alone
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err, transient=True,
                  disable=not err.is_terminal) as bar:
        task = bar.add_task("starting", total=None)

        def progress(done, total):
            bar.update(task, completed=done, total=total, description=f"learning ({config.learner})")

        def stage(message):
            bar.update(task, description=message, completed=0, total=None)

        def interaction(record):
            log.print(interaction_line(record, config.max_interactions), markup=False)

        result = run_plan(config, progress=progress, stage=stage, on_interaction=interaction,
                          resume=resume is not None)
        if figures:
            bar.update(task, description="drawing the figures and the report", completed=0, total=None)
            try:
                write_run_report(result.run_dir)
            except ToptoError as exc:
                # The plan is done and recorded: its figures failing must not hide its outcome.
                err.print(f"topto: warning: {exc}; `topto report {result.run_dir}` tries again", markup=False)
    if as_json:
        out.print(json.dumps(result.summary, indent=2), markup=False)
    else:
        print_summary(result.summary, result.run_dir)


# Typer reads the options from the signature: built from the schema, one place for each option.
plan.__signature__ = inspect.Signature(plan_parameters())
app.command()(plan)


def interaction_line(record: dict, cap: int) -> str:
    """One line per run on the plant, printed as it happens."""
    ratio = record["max_torque_ratio"]
    worst = max(range(len(ratio)), key=ratio.__getitem__)
    learn = "step 1" if record["k"] == 0 else f"relearn {record['learn_s'] * 1e3:.1f} ms"
    marked = f", marked {record['marked']}" if record["marked"] else ""
    # Runs count from 0 (step 1's trajectory, interactions/000): "run 0/0" read as no run at all.
    return (f"run {record['k']:>3} ({record['k'] + 1} of at most {cap}): T = {record['T']:.4f} s, "
            f"{record['violations']} samples over a limit, max |τ|/τmax = {ratio[worst]:.3f} "
            f"(joint {worst + 1}){marked} [{learn}, plant {record['plant_s'] * 1e3:.0f} ms]")


def print_summary(summary: dict, run_dir: str) -> None:
    """The final table: step 1, the loop's outcome, and the peaks per joint."""
    s1 = summary["step1"]
    final = summary.get("final") or {}
    runs = summary.get("interactions") or []
    head = Table(title=f"topto plan — {summary['robot']} / {summary['path']} / {summary['learner']} "
                       f"/ {summary['plant']}", show_header=False)
    head.add_column("what")
    head.add_column("value", justify="right")
    if summary.get("mismatch"):
        head.add_row("mismatch profile", summary["mismatch"]["name"])
    head.add_row("grid", "x".join(map(str, summary["grid"])))
    from topto.app.run_report import boundary_text

    boundary = boundary_text(summary)
    if boundary:
        head.add_row("boundary ṡ(0), ṡ(1)", boundary)
    head.add_row("step 1: trajectory time T", f"{s1['T']:.4f} s")
    head.add_row("step 1: status", s1["status"] + (" (episode cap reached)" if s1["cap_hit"] else ""))
    head.add_row("step 1: episodes", f"{s1['episodes']}")
    head.add_row("step 1: learning time", f"{s1['learn_s']:.3f} s")
    if s1["first_success_episode"] is not None:
        head.add_row("step 1: first success",
                     f"episode {s1['first_success_episode']} after {s1['first_success_s']:.3f} s")
    if s1.get("stall_resets"):
        head.add_row("start-state stall resets", str(s1["stall_resets"]))
    if runs:
        head.add_row("step 1: samples over a limit", str(runs[0]["violations"]))
    if "T" in final:
        head.add_row("final: status", final["status"])
        head.add_row("final: trajectory time T",
                     f"{final['T']:.4f} s ({(final['T_over_step1'] - 1) * 100:+.2f}% on step 1)")
        head.add_row("final: runs on the plant", str(final["interactions"]))
        head.add_row("final: samples over a limit", str(final["violations"]))
        head.add_row("final: states marked", str(final["marked_states"]))
        if final["relearns"]:
            head.add_row("relearning, mean per run", f"{final['relearn_s'] / final['relearns'] * 1e3:.1f} ms")
        head.add_row("plant time, all runs", f"{final['plant_s']:.2f} s")
        if "T_over_oracle" in final:
            head.add_row("final: T / T_oracle", f"{final['T_over_oracle']:.4f}")
    out.print(head)
    joints = Table(title="peaks per joint (fraction of the limit)")
    for col in ("joint", "|q̇|/v", "|q̈|/a", "|τ|/τmax step 1", "|τ|/τmax final"):
        joints.add_column(col, justify="right")
    first = runs[0]["max_torque_ratio"] if runs else None
    last = runs[-1]["max_torque_ratio"] if len(runs) > 1 else None

    def cell(values, k):
        if values is None:
            return ""
        return f"[red]{values[k]:.4g}[/red]" if values[k] > 1 else f"{values[k]:.3f}"

    for k, name in enumerate(summary["joint_names"]):
        joints.add_row(name, f"{s1['peak_velocity_ratio'][k]:.3f}", f"{s1['peak_acceleration_ratio'][k]:.3f}",
                       cell(first, k), cell(last, k))
    out.print(joints)
    if summary.get("baselines"):
        title = "model-based baselines (planned on the nominal model, the oracles on the plant's own; run on the plant)"
        table = Table(title=title)
        for col in ("method", "T [s]", "vs final", "plan time", "samples over a limit", "max |τ|/τmax measured"):
            table.add_column(col, justify="right")
        for name, b in summary["baselines"].items():
            if "T" not in b or not b.get("executed"):
                table.add_row(name, f"{b['T']:.4f}" if "T" in b else "", "", "", "", b.get("error", ""))
                continue
            worst = max(b["max_torque_ratio"])
            versus = f"{(b['T'] / final['T'] - 1) * 100:+.2f}%" if "T" in final else ""
            table.add_row(name, f"{b['T']:.4f}", versus, f"{b['plan_s']:.3f} s", str(b["violations"]),
                          f"[red]{worst:.4g}[/red]" if worst > 1 else f"{worst:.3f}")
        out.print(table)
    if final.get("status") == "max-interactions":
        out.print(f"the loop reached --max-interactions ({final['interactions']}) with "
                  f"{final['violations']} samples still over a limit")
    out.print(f"run directory: {run_dir}", markup=False)


@app.command()
@reports_errors
def compare(
    path: str = typer.Option("line", help="Path (registered name or waypoint file)."),
    learners: str = typer.Option("topto-sarsa,sarsa", help="Learners to compare, comma-separated."),
    seeds: int = typer.Option(3, help="Seeds 0…N−1 per learner."),
    robot: str = typer.Option("topto6", help="Robot."),
    grid: Optional[str] = typer.Option(None, help="Phase grid NxM (default: the path's)."),
    episodes: Optional[int] = typer.Option(None, help="Episode cap per learner."),
    out_dir: Optional[str] = typer.Option(None, "--out", help="Folder for compare.json and compare.png."),
):
    """Learners side by side on step 1 of one path over seeds (the paper's Fig. 7)."""
    from topto.app.experiments import compare as run_compare
    from topto.core.problem import parse_grid

    names = [n.strip() for n in learners.split(",") if n.strip()]
    if not names:
        raise ConfigError(f"--learners needs at least one learner name, got '{learners}'")
    result = run_compare(path, names, seeds, robot, parse_grid(grid) if grid else None, episodes, out_dir)
    table = Table(title=f"{path}: step 1 over {seeds} seeds (grid optimum T = {result['T_dp']:.4f} s)")
    for col in ("learner", "seed", "T [s]", "T / T_dp", "status", "episodes", "first success", "wall"):
        table.add_column(col, justify="right")
    for r in result["rows"]:
        first = (f"ep. {r['first_success_episode']}, {r['first_success_s']:.2f} s"
                 if r["first_success_episode"] else "–")
        table.add_row(r["learner"], str(r["seed"]), f"{r['T']:.4f}", f"{r['T_over_dp']:.4f}", r["status"],
                      str(r["episodes"]), first, f"{r['learn_s']:.2f} s")
    out.print(table)
    out.print(f"figure: {result['figure']}", markup=False)


@app.command()
@reports_errors
def reproduce(
    out_dir: str = typer.Option(os.path.join("runs", "reproduce"), "--out", help="Folder of the report and runs."),
    seed: int = typer.Option(0, help="Seed of every random stream."),
):
    """The paper's two cases on the default MuJoCo plant, with NI-like: report.md and figures."""
    from topto.app.experiments import reproduce as run_reproduce

    target = run_reproduce(out_dir, seed, stage=lambda m: err.print(m, markup=False))
    out.print(f"report: {target}", markup=False)


@app.command()
@reports_errors
def sweep(
    file: str = typer.Argument(..., help="Sweep file (TOML): [axes], [fixed], [[case]]."),
    out_dir: str = typer.Option(..., "--out", help="Folder of the sweep: cases/<id>/ run directories and results.csv."),
    workers: int = typer.Option(1, help="Local worker processes (0: run the cases here, one after another)."),
    scheduler: Optional[str] = typer.Option(
        None, help="Dask scheduler address (e.g. tcp://127.0.0.1:8786): run the cases there."),
    max_cases: int = typer.Option(1000, "--max-cases", help="Refuse a sweep of more cases than this."),
    case_timeout: Optional[float] = typer.Option(
        None, "--case-timeout", metavar="SECONDS",
        help="Stop a case running longer than this (its worker is killed; the case fails with "
             "'timeout after N s' and is retried by the next run). Local workers only."),
):
    """Run many plans — the product of the sweep file's axes — and tabulate them in one
    results.csv; running it again resumes (finished cases are kept). Exit status 1 when a
    case failed (every other case still ran)."""
    from rich.live import Live

    from topto.app.sweep import FINISHED, check_case_timeout, load_sweep, prepare_out, run_sweep
    from topto.core.checks import check_number

    case_timeout = check_case_timeout(case_timeout, workers, scheduler)
    cases = load_sweep(file, max_cases=check_number(max_cases, "--max-cases", 1, integer=True))
    prepare_out(out_dir)
    where = f"Dask at {scheduler}" if scheduler else (f"{workers} worker(s)" if workers else "this process")
    err.print(f"topto sweep: {len(cases.cases)} cases on {where} into {out_dir}", markup=False)
    state = {"text": ""}

    def line(count) -> str:
        return (f"cases: {count['done']} done, {count['running']} running, {count['failed']} failed "
                f"of {count['total']}")

    with Live(console=err, transient=False, auto_refresh=False, redirect_stdout=False,
              redirect_stderr=False) as live:
        def update(count):
            state["text"] = line(count)
            if err.is_terminal:
                live.update(state["text"], refresh=True)

        rows = run_sweep(cases, out_dir, workers=workers, scheduler=scheduler, on_update=update,
                         case_timeout=case_timeout)
    if not err.is_terminal:
        err.print(state["text"], markup=False)
    failed = [r for r in rows if r and r.get("status") not in FINISHED]
    for r in failed:
        err.print(f"failed: {r.get('error') or r.get('status')}", markup=False)
    out.print(os.path.join(out_dir, "results.csv"), markup=False)
    if failed:
        raise typer.Exit(1)


@app.command("sweep-report")
@reports_errors
def sweep_report(out_dir: str = typer.Argument(..., help="The folder of a topto sweep.")):
    """Summary tables and plots across a sweep (report.md and PNG)."""
    from topto.app.sweep_report import sweep_report as write_report

    for file in write_report(out_dir):
        out.print(file, markup=False)


def write_run_report(run_dir: str) -> list[str]:
    """The figures, motion.html and report.html of ``run_dir``; a damaged or unwritable run
    directory is a one-line ConfigError. A motion page that cannot be drawn is a warning."""
    from topto.app.run_report import write_report
    from topto.core.errors import first_line

    try:
        return write_report(run_dir, warn=lambda line: err.print(f"topto: warning: {line}", markup=False))
    except (ValueError, KeyError, TypeError, IndexError, AttributeError, RecursionError, ArithmeticError) as exc:
        # A run directory holds topto's own files; one cut short or edited by hand (summary.json
        # not JSON, a key or a column missing) is answered in one line, not from deep in the drawing.
        raise ConfigError(f"cannot draw the figures of {run_dir}: a file of the run directory is damaged "
                          f"({type(exc).__name__}: {first_line(exc)})") from None
    except OSError as exc:          # read-only, full, or a figure's name taken by a folder
        raise ConfigError(f"cannot write the figures of {run_dir}: {exc.strerror or exc} "
                          f"({exc.filename2 or exc.filename})") from None


@app.command()
@reports_errors
def report(run_dir: str = typer.Argument(..., help="A run directory of topto plan.")):
    """Draw a run directory's figures again (phase plane, torques, convergence, interactions), its
    3-D motion page (motion.html) and report.html."""
    from topto.runs.checkpoint import check_run_dir

    if os.path.isdir(run_dir):
        check_run_dir(run_dir)     # a run directory from elsewhere: refuse files that could run code
    files = write_run_report(run_dir)
    for file in files:
        out.print(file, markup=False)


@app.command()
@reports_errors
def export(
    run_dir: str = typer.Argument(..., help="A run directory of topto plan."),
    fmt: str = typer.Option(..., "--format", metavar="FORMAT",
                            help="ros2-yaml, ros2-json (trajectory_msgs/JointTrajectory), csv or npz "
                                 "(trajectory.csv's columns and the measured tau_<joint>)."),
    rate: Optional[float] = typer.Option(None, "--rate", metavar="HZ",
                                         help="Sample rate [Hz], at most 1e6 (default: 1 / the run's "
                                              "control period)."),
    run: Optional[int] = typer.Option(None, "--run", metavar="K",
                                      help="Export run K, interactions/<K>/ (0: step 1's trajectory) "
                                           "instead of the final run."),
    output: str = typer.Option(..., "-o", "--output", metavar="FILE", help="File to write (atomically)."),
):
    """Write a run's trajectory (the final one, or --run K's) for a controller: checked against the
    run's velocity and acceleration limits at every exported point, refused if any is over."""
    from topto.app.export import export as run_export

    result = run_export(run_dir, fmt, output, rate=rate, run=run)
    which = f"run {result.k}" + (", the final one" if result.final else "") + (", step 1's" if result.k == 0 else "")
    # A law with moving ends is a move to chain at speed: said, since a controller run from rest cannot.
    moving = ("; it starts at ṡ = %g /s and ends at %g /s: chain it, a controller at rest cannot run it alone"
              % result.boundary) if any(result.boundary) else ""
    err.print(f"topto export: {which}: {result.points} points at {result.rate:g} Hz over T = {result.duration:.4f} s"
              f"{', with measured torques' if result.torques else ''}{moving}", markup=False)
    out.print(result.file, markup=False)


@app.command()
@reports_errors
def plugins(as_json: bool = typer.Option(False, "--json", help="Print as JSON.")):
    """List every plugin with its version and what it registers."""
    from topto.plugins import get_registry

    reg = get_registry()
    reg.add_commands(typer.Typer())     # what each plugin's commands are (on a scratch app)
    rows = [{"name": p.name, "version": p.version, "registers": p.registers, "hooks": p.hooks,
             "error": p.error} for p in reg.plugins.values()]
    if as_json:
        out.print(json.dumps(rows, indent=2), markup=False)
        return
    table = Table(title="topto plugins")
    for col in ("plugin", "version", "registers", "status"):
        table.add_column(col)
    for row in rows:
        what = "; ".join(f"{kind}: {', '.join(names)}" for kind, names in sorted(row["registers"].items()))
        table.add_row(row["name"], row["version"], what, "ok" if not row["error"] else f"[red]{row['error']}[/red]")
    out.print(table)


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main() -> None:
    """Console-script entry point: plugins may add commands first.

    Usage errors (unknown option, a value of the wrong type) are printed on one
    line like every other error.
    """
    try:  # Typer ≥ 0.20 vendors click; older releases use click itself
        from typer._click.exceptions import NoArgsIsHelpError, UsageError
    except ImportError:  # pragma: no cover
        from click.exceptions import NoArgsIsHelpError, UsageError

    # `kill PID` (a job scheduler, systemd) stops a run as cleanly as Ctrl-C does.
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        from topto.plugins import get_registry

        get_registry().add_commands(app)
    except ToptoError as exc:
        err.print(f"topto: error: {exc}", markup=False)
        sys.exit(2)
    try:
        code = app(standalone_mode=False)
    except NoArgsIsHelpError as exc:
        out.print(exc.format_message(), markup=False)
        sys.exit(2)
    except UsageError as exc:
        where = f"{exc.ctx.command_path}: " if exc.ctx is not None else ""
        err.print(f"topto: error: {where}{exc.format_message()} (see --help)", markup=False)
        sys.exit(2)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        err.print("topto: interrupted", markup=False)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
