"""The ``comanip`` console script: JSON contracts and user errors without tracebacks."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from server.cli import main

REQUIRED = {"completion_time_s", "final_position_error_m", "final_angle_error_rad", "status", "samples"}


def run_cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "server.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env={**os.environ, **(env or {})},
    )


def test_sim_trial_prints_the_contracted_json():
    proc = run_cli(
        "sim",
        "trial",
        "--leader",
        "human",
        "--follower",
        "human",
        "--task",
        "translation",
        "--direction",
        "left",
        "--seed",
        "1",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data.keys() >= REQUIRED
    assert data["status"] == "completed"
    assert data["samples"]["mocap"] > 0
    assert data["samples"]["ft_left"] > 0


def test_bench_sim_reports_real_time_factor_and_cost_split():
    proc = run_cli("bench", "sim", "--seconds", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["real_time_factor"] > 0
    assert {"physics", "human_model", "sensors", "other"} <= data["tick_cost_split_us"].keys()
    # the lab-matched bare-pybullet anchor ran in the same process, and the lab is its multiple
    anchor = data["anchor"]
    assert anchor["pybullet_calls_per_tick"] == 21
    assert anchor["tick_cost_us"] > 0
    assert data["tick_cost_vs_anchor"] == pytest.approx(data["tick_cost_us"] / anchor["tick_cost_us"])
    lab = data["tick_cost_us"] - data["tick_cost_split_us"]["controller"]
    assert data["lab_tick_cost_vs_anchor"] == pytest.approx(lab / anchor["tick_cost_us"], rel=1e-3)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--task", "jump", "--direction", "left", "--seed", "1"], "'jump'"),
        (["--task", "rotation", "--direction", "up", "--seed", "1"], "'up'"),
        (["--task", "translation", "--direction", "left", "--seed", "x1"], "invalid int value: 'x1'"),
        (["--task", "translation", "--direction", "left", "--seed", "1", "--set", "board.mass_kg=-2"], "board.mass_kg"),
        (
            ["--task", "translation", "--direction", "left", "--seed", "1", "--set", "board.length_m=0"],
            "board.length_m",
        ),
    ],
)
def test_user_errors_are_one_clear_line_without_traceback(args, fragment):
    proc = run_cli("sim", "trial", *args)
    assert proc.returncode == 2
    assert fragment in proc.stderr
    assert "Traceback" not in proc.stderr


def test_hardware_runs_deadline_budget_is_a_number_of_misses(tmp_path: Path):
    proc = run_cli(
        "hardware",
        "run",
        "--config",
        str(tmp_path / "absent.toml"),
        "--task",
        "translation",
        "--direction",
        "left",
        "--miss-budget",
        "-1",
    )
    assert proc.returncode == 2
    assert "--miss-budget: a number of misses, 0 or more, got -1" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_unreadable_robot_model_is_reported_by_path(tmp_path: Path, capsys):
    bad = tmp_path / "baxter.urdf"
    bad.write_text("<robot><link name='x'>")
    code = main(
        [
            "sim",
            "trial",
            "--follower",
            "robot",
            "--task",
            "translation",
            "--direction",
            "left",
            "--seed",
            "1",
            "--set",
            f"robot_urdf={bad}",
        ]
    )
    assert code == 2
    assert str(bad) in capsys.readouterr().err
    missing = tmp_path / "nothing.urdf"
    code = main(
        [
            "sim",
            "trial",
            "--follower",
            "robot",
            "--task",
            "translation",
            "--direction",
            "left",
            "--seed",
            "1",
            "--set",
            f"robot_urdf={missing}",
        ]
    )
    assert code == 2
    assert "not found" in capsys.readouterr().err


def test_sim_trial_with_a_controller_reports_modes_and_safety_events():
    # 8 simulated seconds: the modes EVIC reads come in the first few (the whole trial ran 40).
    proc = run_cli(
        "sim",
        "trial",
        "--controller",
        "evic",
        "--task",
        "translation",
        "--direction",
        "left",
        "--seed",
        "1",
        "--timeout",
        "8",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data.keys() >= REQUIRED
    assert data["controller"] == "evic"
    assert data["mode_timeline"][0]["t"] == 0.0
    assert any(m["mode"] == "left_translation" for m in data["mode_timeline"])
    assert data["safety_events"] == []


def test_unknown_controller_is_a_clear_error():
    proc = run_cli("sim", "trial", "--controller", "pid", "--task", "translation", "--direction", "left", "--seed", "1")
    assert proc.returncode == 2
    assert "'pid'" in proc.stderr


def test_bench_controllers_reports_each_controllers_tick_cost():
    proc = run_cli("bench", "controllers", "--seconds", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert {"evic", "bmvic", "nnpc", "passive"} <= data["controllers"].keys()
    assert all(v["p99_us"] >= v["median_us"] > 0 for v in data["controllers"].values())


def test_the_worst_second_of_deadline_misses_is_counted_on_their_own_times():
    from control.bench import _worst_second

    assert _worst_second([]) == 0
    assert _worst_second([0.0, 0.5, 1.0, 1.2, 3.0]) == 3  # 0.0-1.0 (a window closed at both ends), then 0.5-1.2
    assert _worst_second([0.1 * k for k in range(30)]) == 11


# a busy process beside a paced loop: run alone, after the rest (what it asserts does not depend on speed)
@pytest.mark.realtime
def test_bench_runtime_under_load_reports_both_schedulers_and_the_deadline_budgets_verdict():
    proc = run_cli("bench", "runtime", "--seconds", "0.5", "--load", "1", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["load"] == 1
    for run in (data["normal"], data["fifo"]):
        assert run["ticks"] > 0
        assert run["deadline_misses_worst_second"] <= run["deadline_misses"]
        assert run["budget_would_stop"] == (run["deadline_misses_worst_second"] > run["deadline_budget_per_s"])
    assert data["normal"]["scheduler"] == "normal (not asked)"
    assert (
        data["ratio"]["deadline_misses_fifo_minus_normal"]
        == data["fifo"]["deadline_misses"] - data["normal"]["deadline_misses"]
    )


@pytest.mark.parametrize(
    ("args", "env", "fragment"),
    [
        (
            ["sim", "trial", "--task", "translation", "--direction", "left", "--seed", "-1"],
            {},
            "seed must be a non-negative integer, got -1",
        ),
        (
            ["run-trial", "--task", "translation", "--direction", "left", "--seed", "1", "--backend", "nope"],
            {},
            "backend: Input should be 'sim' or 'hardware' (got 'nope')",
        ),
        (
            ["run-trial", "--task", "translation", "--direction", "left", "--seed", "1", "--trial-id", "../x"],
            {},
            "trial_id: String should match pattern",
        ),
        (["serve", "--port", "99999"], {}, "a port is 0-65535, got 99999"),
        (["export", "hri", "--out", "x"], {"COMANIP_DATABASE_URL": "garbage://"}, "not a database URL"),
        (
            ["export", "hri", "--out", "x"],
            {"COMANIP_DATABASE_URL": "postgresql://u:p@127.0.0.1:1/db"},
            "cannot use the database: connection failed",
        ),
    ],
)
def test_every_user_error_of_the_outside_test_is_one_line_exit_2(tmp_path: Path, args, env, fragment):
    """Issue 15's list of CLI tracebacks: each is now one line naming the value."""
    proc = run_cli(*args, env={"COMANIP_DATA_DIR": str(tmp_path / "data"), **env})
    assert proc.returncode == 2, proc.stderr
    assert fragment in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) <= 3  # argparse's usage lines at most, then the one error


def test_a_reader_that_goes_away_is_no_traceback():
    """``comanip ... --json | head`` (or ``| true``): the pipe closed before the answer."""
    trial = ("sim", "trial", "--task", "translation", "--direction", "left", "--seed", "1", "--json")
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", *trial],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    assert proc.stderr is not None
    proc.stdout.close()  # the reader is gone before anything is written
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0, err
    assert "Traceback" not in err
    assert "BrokenPipeError" not in err


def test_serve_refuses_a_port_in_use_before_it_creates_anything(tmp_path: Path):
    import socket

    with socket.create_server(("127.0.0.1", 0)) as held:
        port = held.getsockname()[1]
        proc = run_cli("serve", "--port", str(port), env={"COMANIP_DATA_DIR": str(tmp_path / "data")})
    assert proc.returncode == 2, proc.stderr
    assert f"port {port} on 127.0.0.1 is in use" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "data").exists()  # no data directory, no operator created


def test_serve_names_a_data_directory_it_cannot_create_or_write(tmp_path: Path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    proc = run_cli("serve", "--port", "0", env={"COMANIP_DATA_DIR": str(blocker / "data")})
    assert proc.returncode == 2, proc.stderr
    assert f"cannot create the data directory {blocker / 'data'}" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_an_unwritable_export_path_is_named(tmp_path: Path, capsys):
    from server.cli import user_error

    try:
        (tmp_path / "file").write_text("x")
        (tmp_path / "file" / "sub").mkdir()
    except OSError as exc:
        message = user_error(exc)
    assert message is not None
    assert str(tmp_path / "file" / "sub") in message
    assert user_error(RuntimeError("a bug")) is None  # a bug keeps its traceback


def operator_add(data_dir: Path, name: str, password: str) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "server.cli", "operator", "add", name, "--password-stdin"]
    return subprocess.run(
        command,
        input=password + "\n",
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "COMANIP_DATA_DIR": str(data_dir)},
    )


@pytest.mark.parametrize(
    ("name", "fragment"),
    [
        ("a", "username: String should have at least 2 characters"),
        ("bob smith", "username: String should match pattern"),
        ("x" * 65, "at most 64"),
    ],
)
def test_operator_add_refuses_the_names_the_api_refuses(tmp_path: Path, name: str, fragment: str):
    proc = operator_add(tmp_path, name, "long enough password")
    assert proc.returncode == 2, proc.stderr
    assert fragment in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_short_password_is_refused_without_being_echoed(tmp_path: Path):
    proc = operator_add(tmp_path, "carol", "short7!")
    assert proc.returncode == 2
    assert "password: String should have at least 8 characters" in proc.stderr
    assert "short7!" not in proc.stderr


def test_every_option_of_every_command_says_what_it_does() -> None:
    import argparse

    from server.cli import build_parser

    missing: list[str] = []

    def walk(parser: argparse.ArgumentParser, path: str) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, f"{path} {name}")
            elif not isinstance(action, argparse._HelpAction) and not action.help:
                missing.append(f"{path} {'/'.join(action.option_strings) or action.dest}")

    walk(build_parser(), "comanip")
    assert missing == []


@pytest.mark.parametrize(
    ("args", "command"),
    [
        (["nnpc", "train", "--config", "experiments/nnpc/train.toml"], "nnpc train"),
        (["nnpc", "eval", "--model", "experiments/nnpc/nnpc_model.npz"], "nnpc eval"),
        (["bench", "nnpc"], "bench nnpc"),
    ],
)
def test_nnpcs_training_commands_name_the_pytorch_extra_when_it_is_missing(args, command):
    # PyTorch hidden as if `make run` had installed the console alone.
    code = f"import sys; sys.modules['torch'] = None; from server.cli import main; sys.exit(main({args!r}))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2, proc.stderr
    assert f"comanip {command} needs PyTorch" in proc.stderr
    assert "pip install -e '.[nnpc]'" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_the_server_and_the_control_process_start_without_importing_scipy():
    """scipy (~3 s of imports on this machine) is imported where a test or a filter first runs,
    not when the server or the 500 Hz control process starts."""
    code = (
        "import sys, server.app, server.cli, control.runtime.worker; print(sorted({m.split('.')[0] for m in "
        "sys.modules} & {'scipy', 'matplotlib', 'pandas', 'torch'}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
