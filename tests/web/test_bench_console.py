"""``comanip bench console`` end to end (its own playwright session: a module of its own, so
that no other test's browser is open in this thread)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


def test_bench_console_reports_latency_ratios_telemetry_and_estop_times() -> None:
    from experiments.bench.console import bench_console
    from server.cli import main

    out = bench_console(browsers=2, samples=20, telemetry_window_s=1.0)
    assert out["browsers"] == 2
    api = out["api_session_view"]
    assert api["no_browsers"]["samples"] == api["with_browsers"]["samples"] == 20
    assert api["ratio_median"] > 0
    assert out["telemetry_hz_per_console"]["min"] > 5  # every console receives the live stream
    assert 0 < out["estop_to_all_consoles_aborted_s"] < 30
    assert main(["bench", "console", "--browsers", "0"]) == 2
