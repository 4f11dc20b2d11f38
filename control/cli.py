"""The control side's subcommands of ``comanip`` (``sim ...``, ``bench sim``)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from control.tasks import TASK_DIRECTIONS


def add_lab_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="lab config file (TOML); defaults reproduce the paper's set-up")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one lab setting, e.g. board.mass_kg=10.3 (repeatable)",
    )


def register(sub: Any) -> None:
    """Add ``sim`` to the top-level subparsers (``bench`` registers its own entries)."""
    sim = sub.add_parser("sim", help="the simulated lab")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True)
    trial = sim_sub.add_parser("trial", help="run one simulated trial and report it")
    trial.add_argument("--leader", default="human", help="who leads: human (the simulated participant)")
    trial.add_argument("--follower", default="human", help="who follows: human or robot")
    trial.add_argument("--sighted", action="store_true", help="a human follower who sees the task (default: blind)")
    trial.add_argument(
        "--controller",
        default=None,
        help="the robot follower's controller: evic, bmvic, nnpc, passive, admittance (implies --follower robot)",
    )
    trial.add_argument("--task", required=True, help=f"one of: {', '.join(TASK_DIRECTIONS)}")
    trial.add_argument(
        "--direction", required=True, help="left|right (translation), cw|ccw (rotation), forward|backward (anterior)"
    )
    trial.add_argument(
        "--seed", type=int, required=True, help="integer seed: participants, noise and biases derive from it"
    )
    trial.add_argument("--timeout", type=float, default=40.0, help="simulated seconds before the trial ends unfinished")
    trial.add_argument(
        "--param",
        dest="params",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a controller parameter over the paper's, e.g. tau_z_threshold_nm=2.5 (evic; repeatable)",
    )
    trial.add_argument("--json", action="store_true", help="print JSON")
    add_lab_options(trial)
    trial.set_defaults(handler=run_trial_command)


def register_bench(bench_sub: Any) -> None:
    sim = bench_sub.add_parser("sim", help="closed-loop lab speed (Baxter, base, board, human, 500 Hz)")
    sim.add_argument("--seconds", type=float, default=20.0, help="simulated seconds to run")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--json", action="store_true", help="print JSON")
    add_lab_options(sim)
    sim.set_defaults(handler=bench_sim_command)
    ctrl = bench_sub.add_parser("controllers", help="per-tick cost of each controller with estimation and safety")
    ctrl.add_argument(
        "--seconds", type=float, default=10.0, help="simulated seconds of recorded observations to replay"
    )
    ctrl.add_argument("--seed", type=int, default=0)
    ctrl.add_argument("--json", action="store_true", help="print JSON")
    ctrl.set_defaults(handler=bench_controllers_command)
    rt = bench_sub.add_parser("runtime", help="real-time loop jitter and the recorder's cost and throughput")
    rt.add_argument("--seconds", type=float, default=5.0, help="wall seconds of real-time loop")
    rt.add_argument("--controller", default="evic")
    rt.add_argument(
        "--load",
        type=int,
        default=0,
        help="busy processes beside it (a starved machine); the loop then runs at normal priority and at SCHED_FIFO",
    )
    rt.add_argument("--json", action="store_true", help="print JSON")
    rt.set_defaults(handler=bench_runtime_command)


def run_trial_command(args: argparse.Namespace) -> dict[str, Any]:
    from control.labconfig_io import load_lab_config, parse_assignments
    from control.trial import run_sim_trial

    config = load_lab_config(args.config, args.overrides)
    params = parse_assignments(args.params)
    follower = args.follower
    controller = args.controller or "admittance"
    if args.controller is not None and follower == "human":
        follower = "robot"
    result = run_sim_trial(
        args.task,
        args.direction,
        seed=args.seed,
        leader=args.leader,
        follower=follower,
        sighted=args.sighted,
        controller=controller,
        config=config,
        timeout_s=args.timeout,
        controller_params=params,
    )
    out = result.to_json()
    out["seed"] = args.seed
    return out


def bench_runtime_command(args: argparse.Namespace) -> dict[str, Any]:
    from control.bench import bench_runtime

    return bench_runtime(args.seconds, controller=args.controller, load=args.load)


def bench_controllers_command(args: argparse.Namespace) -> dict[str, Any]:
    from control.bench import bench_controllers

    return bench_controllers(args.seconds, seed=args.seed)


def bench_sim_command(args: argparse.Namespace) -> dict[str, Any]:
    from control.bench import bench_sim
    from control.labconfig_io import load_lab_config

    return bench_sim(args.seconds, seed=args.seed, config=load_lab_config(args.config, args.overrides))


def register_nnpc(sub: Any, bench_sub: Any) -> None:
    """``nnpc dataset|train|eval`` and ``bench nnpc``."""
    nnpc = sub.add_parser("nnpc", help="NNPC's predictor: data, training, evaluation")
    nsub = nnpc.add_subparsers(dest="nnpc_command", required=True)
    ds = nsub.add_parser("dataset", help="generate human-human training data from simulated dyads")
    ds.add_argument("--out", required=True)
    ds.add_argument("--steps", type=int, required=True, help="about how many 200 Hz twist samples (the paper: 2.5 M)")
    ds.add_argument("--seed", type=int, default=0)
    ds.add_argument("--workers", type=int, default=2)
    ds.add_argument("--json", action="store_true")
    ds.set_defaults(handler=nnpc_dataset_command)
    tr = nsub.add_parser("train", help="train the LSTM with the iterated-prediction curriculum")
    tr.add_argument("--config", required=True, help="e.g. experiments/nnpc/train.toml")
    tr.add_argument("--resume", action="store_true", help="continue from the run's checkpoint")
    tr.add_argument("--json", action="store_true")
    tr.set_defaults(handler=nnpc_train_command)
    ev = nsub.add_parser("eval", help="RMSE per horizon on held-out dyads, with baselines, and a plot")
    ev.add_argument("--model", required=True)
    ev.add_argument("--data", default="data/nnpc")
    ev.add_argument("--windows", type=int, default=256)
    ev.add_argument("--plot", default="artifacts/nnpc_predictions.png")
    ev.add_argument("--json", action="store_true")
    ev.set_defaults(handler=nnpc_eval_command)
    bn = bench_sub.add_parser(
        "nnpc", help="per-tick cost of the exact sliding-window scheme and the streaming predictor"
    )
    bn.add_argument("--model", default=None, help="model file (default: the shipped one)")
    bn.add_argument("--ticks", type=int, default=400)
    bn.add_argument("--json", action="store_true")
    bn.set_defaults(handler=bench_nnpc_command)


def nnpc_dataset_command(args: argparse.Namespace) -> dict[str, Any]:
    from control.nnpc.dataset import generate_dataset

    return generate_dataset(args.out, args.steps, seed=args.seed, workers=args.workers)


def _needs_torch(command: str) -> None:
    """PyTorch is an extra (``nnpc``): the console and the 500 Hz loop run without it."""
    import importlib.util

    from control.errors import ComanipError

    if importlib.util.find_spec("torch") is None:
        raise ComanipError(
            f"comanip {command} needs PyTorch, which the console does not install: "
            ".venv/bin/pip install -e '.[nnpc]' (make test installs it)"
        )


def nnpc_train_command(args: argparse.Namespace) -> dict[str, Any]:
    _needs_torch("nnpc train")
    from control.nnpc.train import load_train_config, train

    return train(load_train_config(args.config), resume=args.resume, progress_bar=True)


def nnpc_eval_command(args: argparse.Namespace) -> dict[str, Any]:
    _needs_torch("nnpc eval")
    from control.nnpc.evaluate import evaluate

    return evaluate(args.model, args.data, windows=args.windows, plot=args.plot)


def bench_nnpc_command(args: argparse.Namespace) -> dict[str, Any]:
    _needs_torch("bench nnpc")
    from control.nnpc.evaluate import bench_nnpc
    from control.nnpc.model import shipped_model_path

    return bench_nnpc(args.model or shipped_model_path(), ticks=args.ticks)


def register_hardware(sub: Any) -> None:
    """``hardware check``, ``hardware netft``, ``hardware run``: the real lab's devices."""
    hw = sub.add_parser("hardware", help="the lab's hardware: preflight, one Net F/T box, the control loop")
    hw_sub = hw.add_subparsers(dest="hardware_command", required=True)
    check = hw_sub.add_parser("check", help="preflight: connect every device read-only and report its status and rate")
    check.add_argument("--config", required=True, help="hardware TOML (see control/backends/hardware/backend.py)")
    check.add_argument("--seconds", type=float, default=2.0, help="how long to read every device")
    check.add_argument(
        "--watchdog",
        action="store_true",
        help="instead: measure the base driver's own command watchdog from its odometry (moves the base ~2.5 cm "
        "forward; nobody at the board)",
    )
    check.add_argument(
        "--frames",
        action="store_true",
        help="instead: check each F/T sensor's axes and signs while the operator pushes the board in named directions",
    )
    check.add_argument(
        "--push-url", default=None, help="with --frames: the SITL lab's control URL, which pushes instead of a person"
    )
    check.add_argument("--json", action="store_true")
    check.set_defaults(handler=hardware_check_command)
    netft = hw_sub.add_parser("netft", help="read samples from one ATI Net F/T box (RDT over UDP)")
    netft.add_argument("--host", required=True)
    netft.add_argument("--port", type=int, default=49152)
    netft.add_argument("--samples", type=int, default=10)
    netft.add_argument("--http-port", type=int, default=80, help="where the box serves netftapi2.xml")
    netft.add_argument(
        "--counts-per-force", type=float, default=None, help="override the box's calibration (with --counts-per-torque)"
    )
    netft.add_argument("--counts-per-torque", type=float, default=None)
    netft.add_argument("--timeout", type=float, default=5.0)
    netft.add_argument("--json", action="store_true")
    netft.set_defaults(handler=hardware_netft_command)
    run = hw_sub.add_parser(
        "run", help="one whole trial on the hardware (--task), or the loop for --seconds (--dry-run: read only)"
    )
    run.add_argument("--config", required=True, help="hardware TOML (comanip sitl writes one for its lab)")
    run.add_argument(
        "--controller",
        default=None,
        help="evic, nnpc, bmvic, passive, admittance (default: passive without --task, evic with it)",
    )
    run.add_argument(
        "--task", default=None, help="translation or rotation: run one whole trial, shown on the leader's tablet"
    )
    run.add_argument("--direction", default=None, help="left/right (translation), cw/ccw (rotation)")
    run.add_argument(
        "--seed", type=int, default=0, help="the trial's seed (the SITL lab draws its simulated participant from it)"
    )
    run.add_argument("--timeout", type=float, default=40.0, help="the trial ends unfinished after this many seconds")
    run.add_argument("--out", default=None, help="keep the trial file in this directory")
    run.add_argument("--seconds", type=float, default=10.0, help="without --task: how long to run the loop")
    run.add_argument("--rate", type=float, default=500.0, help="without --task: the loop's rate (Hz)")
    run.add_argument("--dry-run", action="store_true", help="read every sensor, command nothing")
    run.add_argument(
        "--miss-budget",
        type=int,
        default=None,
        help="with --task: deadline misses in one second before a safe stop (default: the control process's, 25)",
    )
    run.add_argument("--json", action="store_true")
    run.set_defaults(handler=hardware_run_command)
    bench = hw_sub.add_parser("bench", help="same as `comanip bench hardware`")
    _bench_hardware_args(bench)


def register_safety_monitor(sub: Any) -> None:
    """``safety-monitor``: the process that stops the robot when the control process cannot."""
    from control.backends.hardware.safety_monitor import add_arguments

    monitor = sub.add_parser(
        "safety-monitor",
        help="stop the robot (arms held, base at zero) when the control process dies or stalls (started by the "
        "hardware backend)",
    )
    add_arguments(monitor)
    monitor.set_defaults(handler=safety_monitor_command)


def safety_monitor_command(args: argparse.Namespace) -> None:
    from control.backends.hardware.safety_monitor import run

    if args.config:
        from control.backends.hardware.backend import load_hardware_config

        hw = load_hardware_config(args.config)
        code = run(args, dict(hw.ros), hw.safety_monitor)
    else:
        code = run(args)
    if code:
        raise SystemExit(code)


def _bench_hardware_args(parser: Any) -> None:
    parser.add_argument("--config", required=True, help="hardware TOML (e.g. the SITL lab's)")
    parser.add_argument(
        "--seconds", type=float, default=5.0, help="wall seconds of each loop (hardware, then the simulated baseline)"
    )
    parser.add_argument("--controller", default="evic")
    parser.add_argument(
        "--load",
        type=int,
        default=0,
        help="N busy processes beside the loop; with N > 0 the hardware loop runs twice, at normal priority and with "
        "real-time scheduling",
    )
    parser.add_argument("--json", action="store_true")
    parser.set_defaults(handler=bench_hardware_command)


def register_sitl(sub: Any, bench_sub: Any) -> None:
    """``sitl``: the software-in-the-loop lab; ``bench hardware``: the loop through it."""
    sitl = sub.add_parser(
        "sitl", help="the software-in-the-loop lab: the pybullet lab behind Net F/T, NatNet and rosbridge on loopback"
    )
    sitl.add_argument(
        "--out",
        required=True,
        help="directory for hardware.toml (point `hardware run` and `serve` at it) and sitl.json",
    )
    sitl.add_argument(
        "--seed", type=int, default=0, help="seeds the lab (each trial's participant comes from the trial's seed)"
    )
    sitl.add_argument(
        "--natnet-version", default="3.1", help="the NatNet layout Motive streams: 3.0, 3.1, 4.0, 4.1 ... 4.4"
    )
    sitl.add_argument(
        "--mocap",
        default="natnet",
        choices=("natnet", "cortex"),
        help="the motion capture the lab serves: Motive's NatNet or Motion Analysis Cortex (the paper's)",
    )
    sitl.add_argument(
        "--fault",
        action="append",
        default=[],
        help="NAME[:ARG][@SECONDS] after the next trial starts (repeatable; list: control/sitl/lab.py)",
    )
    sitl.add_argument(
        "--arm-start",
        default="paper",
        help="paper (arms at q_cmd, holding the board), neutral or random (arms free: soft-start checks)",
    )
    sitl.add_argument(
        "--control-port", type=int, default=0, help="the control port (status, faults, tablet); 0 picks a free one"
    )
    sitl.add_argument(
        "--base-watchdog-s",
        type=float,
        default=0.5,
        help="the base driver's command watchdog: its last twist is followed this long (common drivers: 0.5-1.0 s)",
    )
    sitl.add_argument(
        "--timing-probe-s",
        type=float,
        default=0.5,
        help="[hardware.timing] probe_s of the hardware.toml it writes: the loop's timing paced before each trial (0: "
        "none)",
    )
    sitl.add_argument(
        "--ros-latency-ms",
        type=float,
        default=1.0,
        help="rosbridge's delay each way between the websocket and the robot (an assumption: 1 ms on one machine)",
    )
    sitl.add_argument(
        "--torque-bandwidth-hz",
        type=float,
        default=25.0,
        help="Baxter's series-elastic actuators deliver torque through this first-order lag (an assumption: 25 Hz; 0: "
        "instant)",
    )
    sitl.add_argument(
        "--gravity-error",
        type=float,
        default=0.0,
        help="the share of the arms' gravity torque Baxter's own gravity model misses (0-0.5; it knows nothing of the "
        "F/T sensors)",
    )
    sitl.add_argument("--json", action="store_true", help="print the lab's addresses as JSON once it is up")
    sitl.set_defaults(handler=sitl_command)
    _bench_hardware_args(
        bench_sub.add_parser(
            "hardware",
            help="the 500 Hz loop on the hardware backend (all devices live) against bench runtime on the sim backend",
        )
    )


def sitl_command(args: argparse.Namespace) -> dict[str, Any] | None:
    from control.backends.hardware.mocap import parse_version
    from control.errors import ConfigError
    from control.sitl.server import SitlServer
    from control.validate import integer

    integer("--seed", args.seed)
    try:
        version = parse_version(args.natnet_version)
    except ValueError as exc:
        raise ConfigError(f"--natnet-version: {exc}") from None
    if not 0.0 < args.base_watchdog_s <= 60.0:
        raise ConfigError(f"--base-watchdog-s must be within 0-60 s, got {args.base_watchdog_s}")
    sitl = SitlServer(
        args.out,
        faults=args.fault,
        control_port=args.control_port,
        seed=args.seed,
        natnet_version=version,
        mocap=args.mocap,
        arm_start=args.arm_start,
        base_watchdog_s=args.base_watchdog_s,
        gravity_error=args.gravity_error,
        ros_latency_s=args.ros_latency_ms / 1000.0,
        timing_probe_s=args.timing_probe_s,
        torque_bandwidth_hz=args.torque_bandwidth_hz,
    )
    info = sitl.start()
    print(
        json.dumps(info)
        if args.json
        else f"SITL lab up: {info['hardware_config']} (control {info['control_url']}); Ctrl-C stops it",
        flush=True,
    )
    sitl.serve()
    return None


def bench_hardware_command(args: argparse.Namespace) -> dict[str, Any]:
    from control.backends.hardware.trial import bench_hardware

    return bench_hardware(args.config, seconds=args.seconds, controller=args.controller, load=args.load)


def hardware_check_command(args: argparse.Namespace) -> dict[str, Any]:
    from control.backends.hardware.backend import load_hardware_config
    from control.backends.hardware.loop import preflight

    config = load_hardware_config(args.config)
    if args.frames:
        from control.backends.hardware.frames import check_frames

        push = None
        if args.push_url:
            import urllib.request

            def push(direction: tuple[float, float, float], where: str) -> None:
                body = json.dumps({"force_n": [20.0 * v for v in direction], "seconds": 1.5, "at": where}).encode()
                request = urllib.request.Request(
                    args.push_url.rstrip("/") + "/push",
                    data=body,
                    method="POST",
                    headers={"Content-Type": "application/json"},
                )
                with urllib.request.urlopen(request, timeout=5.0):
                    pass

        args.fails_when_not_ok = True
        return check_frames(config, tell=lambda text: print(text, file=sys.stderr, flush=True), push=push)
    if args.watchdog:
        from control.backends.hardware.watchdog import measure_base_watchdog, result_path

        result = measure_base_watchdog(config.ros, config.odom_topic, limit_s=config.base_watchdog_max_s)
        path = result_path(args.config)
        path.write_text(json.dumps(result, indent=2) + "\n")
        result["written"] = str(path)
        args.fails_when_not_ok = True
        return result
    return preflight(config, args.seconds)


def hardware_netft_command(args: argparse.Namespace) -> dict[str, Any]:
    from control.backends.hardware.netft import NetFTCalibration, read_samples
    from control.errors import ConfigError

    if args.samples < 1:
        raise ConfigError("--samples must be at least 1")
    if (args.counts_per_force is None) != (args.counts_per_torque is None):
        raise ConfigError("give both --counts-per-force and --counts-per-torque, or neither")
    calibration = (
        NetFTCalibration(args.counts_per_force, args.counts_per_torque) if args.counts_per_force is not None else None
    )
    return read_samples(
        args.host, args.port, args.samples, calibration=calibration, http_port=args.http_port, timeout_s=args.timeout
    )


def hardware_run_command(args: argparse.Namespace) -> dict[str, Any]:
    if args.task is not None:
        from control.backends.hardware.trial import run_hardware_trial
        from control.errors import ConfigError
        from control.tasks import TASK_DIRECTIONS
        from control.validate import integer, positive

        if args.task not in TASK_DIRECTIONS:
            raise ConfigError(f"--task: unknown {args.task!r}; known: {', '.join(TASK_DIRECTIONS)}")
        if args.direction is None:
            raise ConfigError(f"--direction is required with --task ({' or '.join(TASK_DIRECTIONS[args.task])})")
        integer("--seed", args.seed)
        positive("--timeout", args.timeout)
        if args.miss_budget is not None and args.miss_budget < 0:
            raise ConfigError(f"--miss-budget: a number of misses, 0 or more, got {args.miss_budget}")
        return run_hardware_trial(
            args.config,
            controller=args.controller or "evic",
            task=args.task,
            direction=args.direction,
            seed=args.seed,
            timeout_s=args.timeout,
            out_dir=args.out,
            dry_run=args.dry_run,
            os_realtime=True,
            miss_budget_per_s=args.miss_budget,
        )
    args.controller = args.controller or "passive"
    from control.backends.hardware.backend import HardwareBackend, load_hardware_config
    from control.backends.hardware.loop import run_loop
    from control.config import LabConfig
    from control.controllers import make_controller
    from control.controllers.base import ControllerContext
    from control.pipeline import FollowerPipeline
    from control.safety import SafetyLayer

    lab = LabConfig()
    backend = HardwareBackend(load_hardware_config(args.config), dry_run=args.dry_run or None)
    pipeline = FollowerPipeline(
        make_controller(args.controller, ControllerContext(board=lab.board, sensors=lab.sensors, mecanum=lab.mecanum)),
        SafetyLayer(backend.safety_config()),
    )
    from control.runtime.signals import stop_signals_as_interrupt

    backend.connect()
    try:
        with stop_signals_as_interrupt():  # SIGTERM, SIGHUP: as Ctrl-C, the robot held on the way out
            return run_loop(backend, pipeline, args.seconds, args.rate)
    finally:
        backend.disconnect()
