"""``comanip``: one console script with subcommands.

comanip sim trial --leader human --follower human --task translation --direction left --seed 1 --json
comanip bench sim --seconds 20 --json
comanip bench console --browsers 10 --json
comanip bench study --participants 16 --workers 2 --json
comanip serve --host 127.0.0.1 --port 8000
comanip export hri --format csv --out exports/
comanip metrics data/trials/TRIAL.arrows --json
comanip metrics --csv trial.csv --task translation --json
comanip report hri --out reports/hri
comanip triggers --simulate 10 --out reports/triggers --json
comanip operator add alice --password-stdin
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any

from control import cli as control_cli
from control.errors import ComanipError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="comanip", description="Human-robot co-manipulation studies: lab, controllers, protocol."
    )
    sub = parser.add_subparsers(dest="command", required=True)
    control_cli.register(sub)
    bench = sub.add_parser("bench", help="benchmarks (JSON with --json)")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    control_cli.register_bench(bench_sub)
    analysis = bench_sub.add_parser("analysis", help="the time to analyse a study (per-trial metrics and every table)")
    analysis.add_argument("--trials", type=int, default=400)
    analysis.add_argument(
        "--files", action="store_true", help="write the trials as trial files first and time reading them back"
    )
    analysis.add_argument("--json", action="store_true")
    analysis.set_defaults(handler=bench_analysis_command)
    console = bench_sub.add_parser(
        "console", help="the console's responsiveness with many browsers on one session (needs Chromium)"
    )
    console.add_argument("--browsers", type=int, default=10)
    console.add_argument("--samples", type=int, default=200, help="API requests timed with and without the browsers")
    console.add_argument(
        "--view",
        action="store_true",
        help="instead: the click-to-next-step latency of the protocol's steps with the 3D view shown and hidden "
        "(software WebGL)",
    )
    console.add_argument("--participants", type=int, default=3, help="with --view: sessions timed in each mode")
    console.add_argument("--json", action="store_true")
    console.set_defaults(handler=bench_console_command)
    bserver = bench_sub.add_parser(
        "server",
        help="many operators and participants against two sites on one database: p50/p99 per route, 5xx, lost writes, "
        "running trials per site",
    )
    bserver.add_argument(
        "--clients",
        type=_counts,
        default=(1, 10, 50),
        help="simulated users per run, comma-separated (default 1,10,50; a fifth operators); a run each, with its "
        "anchor",
    )
    bserver.add_argument("--seconds", type=float, default=60.0, help="how long the clients run, per database")
    bserver.add_argument(
        "--database",
        choices=("sqlite", "postgresql", "both"),
        default="both",
        help="PostgreSQL: a temporary cluster the bench starts, unless --database-url",
    )
    bserver.add_argument("--database-url", default=None, help="a PostgreSQL URL to use instead (an empty database)")
    bserver.add_argument("--seed", type=int, default=0, help="the clients' random choices")
    bserver.add_argument(
        "--streams",
        type=int,
        default=0,
        help="live streams held open on the E-STOP probe's site (past the server's caps: refused 429, counted)",
    )
    bserver.add_argument("--json", action="store_true")
    bserver.set_defaults(handler=bench_server_command, fails_when_not_ok=True)
    bstudy = bench_sub.add_parser(
        "study",
        help="a whole virtual study timed: wall, trials/s, CPU per trial and its split, against the bare-pybullet "
        "anchor",
    )
    bstudy.add_argument("--participants", type=int, default=16)
    bstudy.add_argument("--workers", type=int, default=2)
    bstudy.add_argument("--seed", type=int, default=1)
    bstudy.add_argument(
        "--trials", type=int, default=None, help="trials per session (a pilot; the paper's design by default)"
    )
    bstudy.add_argument(
        "--max-attempts", type=int, default=None, help="attempts at each scheduled trial (default: the virtual study's)"
    )
    bstudy.add_argument(
        "--out", default=None, help="keep the study's directory here (default: a temporary one, removed)"
    )
    bstudy.add_argument(
        "--anchor-seconds", type=float, default=4.0, help="simulated seconds of the bare-pybullet anchor"
    )
    bstudy.add_argument("--json", action="store_true")
    bstudy.set_defaults(handler=bench_study_command)
    worker = sub.add_parser("control-worker", help="the 500 Hz control process (started by the supervisor)")
    worker.add_argument("--fd", type=int, required=True, help="file descriptor of the socket to the server")
    worker.add_argument(
        "--stop-fd",
        type=int,
        default=None,
        help="file descriptor of the E-STOP listener's own line (a datagram socket)",
    )
    worker.set_defaults(handler=control_worker_command)
    listener = sub.add_parser("estop-listener", help="the E-STOP's own listener process (started by the server)")
    listener.add_argument("--fd", type=int, required=True, help="file descriptor of the socket to the server")
    listener.set_defaults(handler=estop_listener_command)
    register_runtime(sub)
    control_cli.register_hardware(sub)
    control_cli.register_safety_monitor(sub)
    control_cli.register_nnpc(sub, bench_sub)
    control_cli.register_sitl(sub, bench_sub)
    serve = sub.add_parser("serve", help="start the web server")
    serve.add_argument("--host", default=None, help="default: COMANIP_HOST or 127.0.0.1")
    serve.add_argument("--port", type=tcp_port, default=None, help="default: COMANIP_PORT or 8000")
    serve.add_argument(
        "--fast",
        action="store_true",
        help="run the simulated lab as fast as it goes, not in real time (scripts; default: COMANIP_REALTIME or real "
        "time)",
    )
    serve.set_defaults(handler=serve_command)
    audit = sub.add_parser("audit", help="the audit log")
    audit_sub = audit.add_subparsers(dest="audit_command", required=True)
    verify = audit_sub.add_parser(
        "verify", help="check the audit log's hash chain (exit 1 when a row was changed, removed or inserted)"
    )
    verify.add_argument("--json", action="store_true")
    verify.set_defaults(handler=audit_verify_command, fails_when_not_ok=True)
    export = sub.add_parser("export", help="export a study's participants, trials, metrics, surveys and audit log")
    export.add_argument("study", help="study key (hri, hhi, ...)")
    export.add_argument("--format", choices=("csv", "parquet"), default="csv")
    export.add_argument("--out", required=True, help="directory to write into")
    export.add_argument("--personal", action="store_true", help="include demographics and consent (personal data)")
    export.add_argument("--json", action="store_true", help="print what was written as JSON")
    export.set_defaults(handler=export_command)
    export_trial = sub.add_parser(
        "export-trial", help="one recorded trial file as MCAP (opens in Foxglove), Parquet, Arrow or CSV"
    )
    export_trial.add_argument("trial_file", help="the trial's .arrows file (in the data directory's trials/)")
    export_trial.add_argument("--format", choices=("mcap", "parquet", "arrow", "csv"), default="mcap")
    export_trial.add_argument(
        "--out", default=None, help="the file to write (default: beside the trial file, the format's extension)"
    )
    export_trial.add_argument("--json", action="store_true", help="print what was written as JSON")
    export_trial.set_defaults(handler=export_trial_command)
    metrics = sub.add_parser("metrics", help="the paper's per-trial metrics of a recorded trial or a CSV")
    metrics.add_argument("trial_file", nargs="?", help="a recorded trial (.arrows)")
    metrics.add_argument(
        "--csv", help="a CSV with t, x, y, theta_z, fx, fy, fz, tx, ty, tz (see server/analysis/series.py)"
    )
    metrics.add_argument(
        "--task", choices=("translation", "rotation"), help="the CSV's task (a trial file knows its own)"
    )
    metrics.add_argument("--json", action="store_true")
    metrics.set_defaults(handler=metrics_command)
    report = sub.add_parser("report", help="a study's analysis as an HTML report with tables and plots")
    report.add_argument("study", help="study key (hri, ...)")
    report.add_argument("--out", required=True, help="directory to write into")
    report.add_argument("--all-trials", action="store_true", help="every completed trial, not only the analysed ones")
    report.add_argument("--json", action="store_true")
    report.set_defaults(handler=report_command)
    triggers = sub.add_parser(
        "triggers", help="torque-trigger analysis of human-human trials; EVIC thresholds from data"
    )
    source = triggers.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--simulate", type=int, metavar="DYADS", help="simulate this many blind dyads per task direction in the lab"
    )
    source.add_argument(
        "--trials", nargs="+", metavar="FILE", help="recorded human-human trial files (.arrows; the leader's sensors)"
    )
    triggers.add_argument(
        "--out",
        default="artifacts/triggers",
        help="directory for triggers.json, triggers.png and evic_thresholds.toml (default: artifacts/triggers)",
    )
    triggers.add_argument("--json", action="store_true")
    triggers.set_defaults(handler=triggers_command)
    calibrate = sub.add_parser(
        "calibrate",
        help="the simulated people against the paper's blind human-human data, cell by cell (--fit: fit their "
        "population)",
    )
    calibrate.add_argument("--dyads", type=int, default=32, help="blind dyad trials per task direction (default 32)")
    calibrate.add_argument("--seed", type=int, default=1000, help="the first dyad's seed")
    calibrate.add_argument(
        "--targets",
        default=None,
        help="a calibration-targets TOML (default: experiments/analysis/calibration_targets.toml)",
    )
    calibrate.add_argument(
        "--population", default=None, help="a population TOML to check (default: control/humans/population.toml)"
    )
    calibrate.add_argument(
        "--fit",
        action="store_true",
        help="search the population's fitted parameters first (see experiments/analysis/calibrate_hhi.py)",
    )
    calibrate.add_argument("--fit-dyads", type=int, default=6, help="dyads per direction for each candidate of the fit")
    calibrate.add_argument("--budget-s", type=float, default=1500.0, help="the fit's time budget")
    calibrate.add_argument("--write", default=None, metavar="FILE", help="with --fit: write the fitted population here")
    calibrate.add_argument("--json", action="store_true")
    calibrate.set_defaults(handler=calibrate_command)
    virtual = sub.add_parser(
        "virtual-study", help="simulated participants run the whole protocol through the REST API, then the report"
    )
    virtual.add_argument("--participants", type=int, default=16)
    virtual.add_argument("--seed", type=int, default=1)
    virtual.add_argument("--workers", type=int, default=2, help="parallel servers (each with its own simulated lab)")
    virtual.add_argument("--study", choices=("hri", "hhi"), default="hri")
    virtual.add_argument(
        "--trials",
        type=int,
        default=None,
        metavar="N",
        help="a pilot: N trials of each task type each way (hri), N runs of each task in each condition (hhi); "
        "default: 3",
    )
    virtual.add_argument(
        "--max-attempts",
        type=int,
        default=2,
        metavar="N",
        help="attempts at each scheduled trial (hri) before it is left as never completed; default: 2",
    )
    virtual.add_argument(
        "--out", default=None, help="directory for the workers' data and the report (default: a new temporary one)"
    )
    virtual.add_argument(
        "--resume",
        default=None,
        metavar="DIR",
        help="go on with the run in DIR (its --out): the participants it finished are kept, the others run",
    )
    virtual.add_argument(
        "--reference",
        default=None,
        help="human-human reference values (the reference.toml a --study hhi run writes); default: the paper's blind "
        "dyads",
    )
    virtual.add_argument(
        "--reading",
        choices=("primary", "alternative"),
        default="primary",
        help="how the simulated participants read each controller's operating instructions: the study file's reading, "
        "or its second plausible one (the sensitivity run)",
    )
    virtual.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default=None,
        metavar="ADDRESS",
        help="the --workers as Ray actors: on the cluster at ADDRESS, or a local Ray (needs comanip[ray])",
    )
    virtual.add_argument(
        "--place-timeout",
        type=float,
        default=120.0,
        metavar="S",
        help="with --ray: how long Ray may take to place a worker's actor before the worker leaves the pool",
    )
    virtual.add_argument(
        "--node-local",
        action="store_true",
        help="with --ray: each actor keeps its servers' data on its own node's disk, and its participants' trial "
        "files are copied into --out (by default an actor that sees --out itself writes there)",
    )
    virtual.add_argument(
        "--progress",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="show participants done, running and failed on stderr while the study runs (a bar on a terminal)",
    )
    virtual.add_argument("--json", action="store_true")
    virtual.set_defaults(handler=virtual_study_command)
    pw = sub.add_parser(
        "power",
        help="how many participants a comparison needs: the share of simulated studies in which the test finds it, "
        "per number of participants",
    )
    pw.add_argument(
        "--comparison",
        required=True,
        metavar="A-vs-B:METRIC:TASK",
        help="e.g. evic-vs-nnpc:mtm:translation, nnpc-vs-hhi_blind:completion_time_s:rotation",
    )
    pw.add_argument(
        "--participants",
        type=_counts,
        default=(8, 12, 16, 24, 32),
        metavar="N,N,...",
        help="numbers of participants (default 8,12,16,24,32)",
    )
    pw.add_argument(
        "--replicates", type=int, default=20, help="simulated studies per number of participants (default 20)"
    )
    pw.add_argument(
        "--test",
        choices=("paired", "paper"),
        default="paired",
        help="paired: the within-subject paired t-test on participants' means (holds its alpha); paper: the paper's "
        "unpaired t-test over the analysed trials (default paired; against a human-human reference, the paper's)",
    )
    pw.add_argument(
        "--null",
        action="store_true",
        help="each participant's two conditions swapped at random: no true difference, so the share found is the "
        "configuration's false-positive rate",
    )
    pw.add_argument("--seed", type=int, default=1)
    pw.add_argument("--workers", type=int, default=2, help="parallel servers of the virtual studies")
    pw.add_argument(
        "--pool",
        default=None,
        metavar="DIR",
        help="draw the replicates from this virtual study's participants (its --out) instead of running one",
    )
    pw.add_argument(
        "--pool-participants",
        type=int,
        default=None,
        metavar="P",
        help="the size of the virtual study to draw from (default: the largest N)",
    )
    pw.add_argument(
        "--fresh", action="store_true", help="a new virtual study for every replicate (no shared participants; costly)"
    )
    pw.add_argument("--alpha", type=float, default=0.05, help="the test's significance level (default 0.05)")
    pw.add_argument(
        "--reference",
        default=None,
        help="human-human reference values for hhi_blind / hhi_sighted (default: the paper's blind dyads)",
    )
    pw.add_argument(
        "--trials",
        type=int,
        default=None,
        metavar="N",
        help="the virtual studies as a pilot (see virtual-study --trials)",
    )
    pw.add_argument(
        "--max-attempts",
        type=int,
        default=None,
        metavar="N",
        help="attempts at each scheduled trial in the virtual studies (default 2)",
    )
    pw.add_argument(
        "--out",
        default=None,
        help="directory for the studies, power.json, power.png and power.html (default: a new temporary one)",
    )
    pw.add_argument("--json", action="store_true")
    pw.set_defaults(handler=power_command)
    operator = sub.add_parser("operator", help="operator accounts")
    op_sub = operator.add_subparsers(dest="operator_command", required=True)
    add = op_sub.add_parser("add", help="create an operator (password read from stdin)")
    add.add_argument("username")
    add.add_argument(
        "--password-stdin", action="store_true", required=True, help="read the password from standard input"
    )
    add.set_defaults(handler=operator_add_command)
    _fill_help(parser)
    return parser


# What the common options mean, where a command gives no help of its own (`comanip X --help`).
OPTION_HELP = {
    "json": "print the result as JSON",
    "seed": "the seed everything random derives from (the same seed gives the same result)",
    "controller": "the robot's controller (evic, bmvic, nnpc, passive, admittance)",
    "task": "translation, rotation or anterior",
    "direction": "left|right (translation), cw|ccw (rotation), forward|backward (anterior)",
    "timeout": "seconds before it gives up",
    "workers": "processes that run in parallel",
    "trials": "how many trials",
    "windows": "how many prediction windows to evaluate",
    "ticks": "how many control ticks to time",
    "samples": "how many samples to read",
    "seconds": "how long to run, in seconds",
    "participants": "how many simulated participants",
    "browsers": "how many headless browsers",
    "trial_id": "the trial's name (default: from the task, direction and seed)",
    "out": "directory to write into",
    "model": "the trained NNPC model file (.npz)",
    "data": "the dataset directory",
    "plot": "where to write the plot (PNG)",
    "host": "the host name or address",
    "port": "the TCP port",
    "format": "the file format",
    "study": "the study's key (hri, hhi, ...)",
    "username": "the operator's user name",
    "counts_per_torque": "the box's counts per N·m (default: read from the box)",
}


def _fill_help(parser: argparse.ArgumentParser) -> None:
    """Give every option without help of its own the common meaning of its name."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _fill_help(sub)
        elif action.help is None and action.dest in OPTION_HELP:
            action.help = OPTION_HELP[action.dest]


# run-trial starts a control worker through the server's supervisor, so it lives here:
# control/ never imports server/.
def register_runtime(sub: Any) -> None:
    """``run-trial``: one trial through a real control-worker process."""
    run = sub.add_parser("run-trial", help="run one trial through a real control worker process and record it")
    run.add_argument("--backend", default="sim", help="sim (hardware arrives with the hardware backend)")
    run.add_argument("--controller", default="evic")
    run.add_argument("--task", required=True)
    run.add_argument("--direction", required=True)
    run.add_argument("--seed", type=int, required=True)
    run.add_argument("--out", default="data/trials", help="folder for the trial file and its checksum")
    run.add_argument("--trial-id", default=None)
    run.add_argument("--realtime", action="store_true", help="pace the loop at 500 Hz of wall time")
    run.add_argument("--timeout", type=float, default=40.0)
    run.add_argument("--viser", action="store_true", help="serve the live 3D view (its address is printed on stderr)")
    run.add_argument("--viser-port", type=int, default=0, help="port of the 3D view (0: any free port)")
    run.add_argument(
        "--leader",
        default="simulated",
        help="simulated (a participant model) or interactive (you drive the leader from the 3D view; implies "
        "--realtime --viser)",
    )
    run.add_argument("--json", action="store_true")
    control_cli.add_lab_options(run)
    run.set_defaults(handler=run_trial_via_worker)


def run_trial_via_worker(args: argparse.Namespace) -> dict[str, Any]:
    import sys

    from control.errors import ComanipError
    from control.runtime import messages as m
    from control.tasks import make_task
    from control.validate import choice
    from server.supervisor import Supervisor

    make_task(args.task, args.direction)  # fail fast on a bad task, before starting a process
    choice("leader", args.leader, ("simulated", "interactive"))
    if args.config:
        raise ComanipError("run-trial takes --set overrides; --config files arrive with study configs")
    interactive = args.leader == "interactive"
    trial_id = args.trial_id or f"{args.controller}-{args.task}-{args.direction}-s{args.seed}"
    with Supervisor() as sup:
        state = sup.configure(
            backend=args.backend,
            controller=args.controller,
            realtime=args.realtime or interactive,
            out_dir=args.out,
            lab_overrides=args.overrides,
            viser=args.viser or interactive,
            viser_port=args.viser_port,
        )
        if isinstance(state, m.Error):
            raise ComanipError(state.message)
        if state.viser_port:
            print(f"3D view: http://127.0.0.1:{state.viser_port}", file=sys.stderr)
        sup.start_trial(
            trial_id=trial_id,
            task=args.task,
            direction=args.direction,
            seed=args.seed,
            timeout_s=args.timeout,
            leader=args.leader,
        )
        try:
            ended = sup.wait_for(lambda e: isinstance(e, (m.TrialEnded, m.Error)), args.timeout * 20 + 60)
        except KeyboardInterrupt:
            sup.stop_trial("operator pressed Ctrl-C")
            ended = sup.wait_for(lambda e: isinstance(e, m.TrialEnded), 30.0)
        if isinstance(ended, m.Error):
            raise ComanipError(ended.message)
    return {
        "trial_id": ended.trial_id,
        "outcome": ended.outcome,
        "reason": ended.reason,
        "path": ended.path,
        "checksum": ended.checksum,
        "samples": ended.samples,
        "deadline_misses": ended.deadline_misses,
        "sim_time_s": ended.sim_time_s,
        "completion_time_s": ended.result.get("completion_time_s"),
        "final_position_error_m": ended.result.get("final_position_error_m"),
        "final_angle_error_rad": ended.result.get("final_angle_error_rad"),
        "mode_timeline": ended.result.get("follower_mode_changes", []),
    }


def bench_analysis_command(args: argparse.Namespace) -> dict[str, Any]:
    from server.analysis.bench import bench_analysis

    if args.trials < 4:
        raise ComanipError("--trials must be at least 4 (two controllers x two tasks)")
    return bench_analysis(args.trials, files=args.files)


def _counts(text: str) -> tuple[int, ...]:
    try:
        counts = tuple(int(part) for part in text.split(",") if part.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}") from None
    if not counts or any(n < 1 for n in counts):
        raise argparse.ArgumentTypeError(f"expected one or more positive numbers, got {text!r}")
    return counts


def bench_server_command(args: argparse.Namespace) -> dict[str, Any]:
    from experiments.bench.server import bench_server

    databases = ("sqlite", "postgresql") if args.database == "both" else (args.database,)
    return bench_server(
        args.clients, args.seconds, databases, database_url=args.database_url, seed=args.seed, streams=args.streams
    )


def bench_study_command(args: argparse.Namespace) -> dict[str, Any]:
    from experiments.bench.study import bench_study

    return bench_study(
        args.participants,
        args.workers,
        args.seed,
        trials=args.trials,
        max_attempts=args.max_attempts,
        out=args.out,
        anchor_seconds=args.anchor_seconds,
    )


def bench_console_command(args: argparse.Namespace) -> dict[str, Any]:
    from experiments.bench.console import bench_console, bench_console_view

    if args.browsers < 1 or args.samples < 1 or args.participants < 1:
        raise ComanipError("--browsers, --samples and --participants must be at least 1")
    if args.view:
        return bench_console_view(args.participants)
    return bench_console(args.browsers, args.samples)


def control_worker_command(args: argparse.Namespace) -> None:
    from control.runtime.worker import main as worker_main

    worker_main(args.fd, args.stop_fd)


def estop_listener_command(args: argparse.Namespace) -> None:
    from server.estop_process import main as listener_main

    raise SystemExit(listener_main(args.fd))


def serve_command(args: argparse.Namespace) -> None:
    import uvicorn

    from server.app import create_app
    from server.core.config import get_settings

    settings = get_settings()
    # Where it serves (the E-STOP listener sits on the same host and takes presses from these pages).
    settings = settings.model_copy(update={"host": args.host or settings.host, "port": args.port or settings.port})
    if args.fast:
        settings = settings.model_copy(update={"realtime": False})
    from server.core.datadir import DataDirLock

    # Clear one-line refusals before uvicorn starts and before anything is created: the port
    # (held from here on, so that nothing takes it in between), then the data directory.
    sock = _listening_socket(settings.host, settings.port)
    try:
        _usable_data_dir(settings.data_dir)
        probe = DataDirLock(settings.data_dir)
        probe.acquire()
        probe.release()
    except BaseException:
        sock.close()
        raise
    # proxy_headers off: the caller is the TCP peer; X-Forwarded-For counts only from settings.trusted_proxies.
    config = uvicorn.Config(
        create_app(settings), host=settings.host, port=settings.port, log_level="info", proxy_headers=False
    )
    try:
        uvicorn.Server(config).run(sockets=[sock])
    except KeyboardInterrupt:  # Ctrl-C once the server has shut down cleanly (uvicorn re-raises it)
        pass
    finally:
        sock.close()


def _listening_socket(host: str, port: int) -> Any:
    """A socket listening on ``host:port`` for uvicorn, or a one-line error naming the port."""
    import socket

    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
        return socket.create_server((host, port), family=family, backlog=2048)
    except socket.gaierror as exc:
        raise ComanipError(f"cannot serve on {host!r}: {exc.strerror}") from None
    except OSError as exc:
        import errno

        if exc.errno == errno.EADDRINUSE:
            raise ComanipError(
                f"port {port} on {host} is in use (another comanip serve?): choose another with --port or COMANIP_PORT"
            ) from None
        raise ComanipError(f"cannot serve on {host}:{port}: {exc.strerror or exc}") from None


def _usable_data_dir(data_dir: Any) -> None:
    """The data directory exists or can be made, and can be written, or a one-line error."""
    import os

    try:
        data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ComanipError(
            f"cannot create the data directory {data_dir}: {exc.strerror or exc} (set COMANIP_DATA_DIR)"
        ) from None
    if not os.access(data_dir, os.W_OK | os.X_OK):
        raise ComanipError(f"the data directory {data_dir} is not writable by this user (set COMANIP_DATA_DIR)")


def _database() -> Any:
    from server.core.config import get_settings
    from server.core.db import Database

    settings = get_settings()
    return settings, Database(settings.resolved_database_url)


def audit_verify_command(args: argparse.Namespace) -> dict[str, Any]:
    from server.core.audithead import HEAD, AuditHead, head_key
    from server.crud import audit

    settings, database = _database()
    secret = settings.secret_key.encode() if settings.secret_key else None
    if secret is None and (settings.data_dir / "secret_key").exists():
        secret = (settings.data_dir / "secret_key").read_bytes().strip()
    head = AuditHead(settings.data_dir / HEAD, head_key(secret)) if secret is not None else None
    try:
        with database.session() as db:
            return audit.verify(db, head)
    finally:
        database.engine.dispose()


def export_command(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from server.crud import audit, export, studies
    from server.crud.errors import ProtocolViolation

    settings, database = _database()
    try:
        with database.session() as db:
            study = studies.get(db, args.study)
            written = export.write(
                db, study, Path(args.out), args.format, personal=args.personal, data_dir=settings.data_dir
            )
            if args.personal:
                audit.record(db, "cli", "export.personal", "study", study.id, None, {"out": str(args.out)})
    except ProtocolViolation as exc:
        raise ComanipError(str(exc)) from None
    return written


def export_trial_command(args: argparse.Namespace) -> dict[str, Any]:
    """``export-trial``: a trial file as MCAP (its log times on the trial's own clock: the file
    does not know the wall time it began; the server's download does) or as one table."""
    from pathlib import Path

    from server.analysis.series import AnalysisError
    from server.analysis.trialfile import encode, table
    from server.analysis.trialmcap import encode_mcap

    source = Path(args.trial_file)
    out = Path(args.out) if args.out else source.with_suffix(f".{args.format}")
    try:
        data = encode_mcap(source) if args.format == "mcap" else encode(table(source), args.format)
    except AnalysisError as exc:
        raise ComanipError(str(exc)) from None
    try:
        out.write_bytes(data)
    except OSError as exc:
        raise ComanipError(f"cannot write {out}: {exc.strerror or exc}") from None
    return {"trial_file": str(source), "format": args.format, "path": str(out), "bytes": len(data)}


def metrics_command(args: argparse.Namespace) -> dict[str, Any]:
    from server.analysis.metrics import trial_metrics
    from server.analysis.series import AnalysisError, load

    if bool(args.trial_file) == bool(args.csv):
        raise ComanipError("give a trial file or --csv FILE (one of them)")
    try:
        series = load(args.csv or args.trial_file, args.task)
    except AnalysisError as exc:
        raise ComanipError(str(exc)) from None
    return trial_metrics(series)


def report_command(args: argparse.Namespace) -> dict[str, Any]:
    from server.analysis.report import write_report
    from server.analysis.study import analyse
    from server.crud import studies
    from server.crud.errors import ProtocolViolation

    _, database = _database()
    try:
        with database.session() as db:
            study = studies.get(db, args.study)
            analysis = analyse(db, study, analysed_only=not args.all_trials)
            title = study.name
    except ProtocolViolation as exc:
        raise ComanipError(str(exc)) from None
    return write_report(analysis, args.out, title=title)


def triggers_command(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from server.analysis import triggers
    from server.analysis.series import AnalysisError, from_trial_file

    try:
        if args.simulate is not None:
            if args.simulate < 2:
                raise ComanipError("--simulate needs at least 2 dyads (the t-tests need 2 trials a group)")
            traces = triggers.simulate(args.simulate)
            source = f"{args.simulate} simulated blind dyads per task direction"
        else:
            traces = []
            for name in args.trials:
                series = from_trial_file(name)
                traces.append(triggers.trace(series, str(series.meta.get("direction")), trial=name))
            source = f"{len(traces)} recorded trials"
        found = triggers.analyse(traces)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        triggers.plot(found, traces, out / "triggers.png")
        (out / "evic_thresholds.toml").write_text(triggers.evic_config_toml(found, source))
    except AnalysisError as exc:
        raise ComanipError(str(exc)) from None
    result = {
        "source": source,
        "trials": len(traces),
        **triggers.to_json(found),
        "files": [str(out / n) for n in ("triggers.json", "triggers.png", "evic_thresholds.toml")],
    }
    (out / "triggers.json").write_text(json.dumps(result, indent=1))
    return result


def calibrate_command(args: argparse.Namespace) -> dict[str, Any]:
    from pathlib import Path

    from control.humans.params import read_population
    from experiments.analysis import calibrate_hhi as cal

    if args.dyads < 2:
        raise ComanipError("--dyads must be at least 2 (a std needs two trials)")
    targets = cal.load_targets(args.targets)
    population = read_population(args.population) if args.population else None
    fitted = None
    if args.fit:
        fitted = cal.fit(args.fit_dyads, budget_s=args.budget_s, start=population)
        population = fitted["population"]
        if args.write:
            note = (
                f"Fitted by `comanip calibrate --fit` (J {fitted['objective_start']:.3f} -> "
                f"{fitted['objective_end']:.3f}, {fitted['evaluations']} evaluations)."
            )
            Path(args.write).write_text(cal.population_toml(population, note))
    out = cal.check(args.dyads, first_seed=args.seed, population=population, targets=targets)
    if fitted is not None:
        out["fit"] = {k: v for k, v in fitted.items() if k != "population"}
    return out


def virtual_study_command(args: argparse.Namespace) -> dict[str, Any]:
    from experiments.virtual_study import run_virtual_study

    if args.resume is not None and args.out is not None:
        raise ComanipError("--resume DIR goes on in DIR: leave out --out")
    options = {
        "study": args.study,
        "out": args.out,
        "reference": args.reference,
        "trials": args.trials,
        "max_attempts": args.max_attempts,
        "resume": args.resume,
        "ray": args.ray,
        "reading": args.reading,
        "progress": args.progress,
        "place_timeout_s": args.place_timeout,
        "node_local": args.node_local,
    }
    return run_virtual_study(args.participants, args.seed, args.workers, **options)


def power_command(args: argparse.Namespace) -> dict[str, Any]:
    from experiments.power import power

    return power(
        args.comparison,
        args.participants,
        args.replicates,
        seed=args.seed,
        workers=args.workers,
        pool=args.pool,
        pool_participants=args.pool_participants,
        fresh=args.fresh,
        alpha=args.alpha,
        out=args.out,
        reference=args.reference,
        trials=args.trials,
        max_attempts=args.max_attempts,
        test=args.test,
        null=args.null,
    )


def operator_add_command(args: argparse.Namespace) -> dict[str, Any]:
    from sqlalchemy import select

    from server.core.security import hash_password
    from server.crud import audit
    from server.models import Operator
    from server.schemas import OperatorIn

    password = sys.stdin.readline().rstrip("\n")
    OperatorIn(
        username=args.username, password=password
    )  # the API's rules, one validation for both (a ValidationError is one line)
    _, database = _database()
    with database.session() as db:
        if db.scalar(select(Operator).where(Operator.username == args.username)) is not None:
            raise ComanipError(f"operator {args.username!r} exists")
        op = Operator(username=args.username, password_hash=hash_password(password), token_version=0)
        db.add(op)
        db.flush()
        audit.record(db, "cli", "operator.add", "operator", op.id, None, {"username": args.username})
    return {"operator": args.username}


def _print_human(data: dict[str, Any], indent: str = "") -> None:
    for key, value in data.items():
        if isinstance(value, dict):
            print(f"{indent}{key}:")
            _print_human(value, indent + "  ")
        elif isinstance(value, float):
            print(f"{indent}{key}: {value:.4g}")
        else:
            print(f"{indent}{key}: {value}")


def tcp_port(text: str) -> int:
    """A TCP port for argparse (0: any free one)."""
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0-65535, got {port}")
    return port


def user_error(exc: BaseException) -> str | None:
    """One line for a mistake in what the user gave (a value, a path, a database URL), naming
    it; ``None`` for a bug (which keeps its traceback)."""
    from pydantic import ValidationError
    from sqlalchemy.exc import ArgumentError, OperationalError

    if isinstance(exc, ComanipError):
        return str(exc)
    if isinstance(exc, ValidationError):
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "value"
        secret = any(word in where for word in ("password", "secret", "token"))
        return f"{where}: {first.get('msg')}" + ("" if secret else f" (got {first.get('input')!r})")
    if isinstance(exc, OperationalError):
        return f"cannot use the database: {str(exc.orig).splitlines()[0] if exc.orig else exc}"
    if isinstance(exc, ArgumentError):
        return f"not a database URL: {exc}"
    if isinstance(exc, OSError) and exc.filename is not None:
        return f"{exc.filename}: {exc.strerror or exc}"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.handler(args)
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        message = user_error(exc)
        if message is None:
            raise
        print(f"comanip: error: {message}", file=sys.stderr)
        return 2
    if isinstance(result, dict):
        try:
            if getattr(args, "json", False):
                print(json.dumps(result, indent=2))
            else:
                _print_human(result)
            sys.stdout.flush()
        except BrokenPipeError:
            # The reader went away (``comanip ... | head``): the command's work is done; say
            # nothing more, and let the interpreter's last flush go to nowhere.
            import os

            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        if getattr(args, "fails_when_not_ok", False) and result.get("ok") is False:
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
