"""``comanip``: one console script with subcommands.

comanip sim trial --leader human --follower human --task translation --direction left --seed 1 --json
comanip bench sim --seconds 20 --json
comanip serve --host 127.0.0.1 --port 8000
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
    parser = argparse.ArgumentParser(prog="comanip", description="Human-robot co-manipulation studies: lab, controllers, protocol.")
    sub = parser.add_subparsers(dest="command", required=True)
    control_cli.register(sub)
    bench = sub.add_parser("bench", help="benchmarks (JSON with --json)")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    control_cli.register_bench(bench_sub)
    worker = sub.add_parser("control-worker", help="the 500 Hz control process (started by the supervisor)")
    worker.add_argument("--fd", type=int, required=True, help="file descriptor of the socket to the server")
    worker.set_defaults(handler=control_worker_command)
    control_cli.register_runtime(sub)
    control_cli.register_nnpc(sub, bench_sub)
    serve = sub.add_parser("serve", help="start the web server")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.set_defaults(handler=serve_command)
    return parser


def control_worker_command(args: argparse.Namespace) -> None:
    from control.runtime.worker import main as worker_main

    worker_main(args.fd)


def serve_command(args: argparse.Namespace) -> None:
    import uvicorn

    from server.app import create_app

    uvicorn.run(create_app(), host=args.host, port=args.port, log_level="info")


def _print_human(data: dict[str, Any], indent: str = "") -> None:
    for key, value in data.items():
        if isinstance(value, dict):
            print(f"{indent}{key}:")
            _print_human(value, indent + "  ")
        elif isinstance(value, float):
            print(f"{indent}{key}: {value:.4g}")
        else:
            print(f"{indent}{key}: {value}")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.handler(args)
    except ComanipError as exc:
        print(f"comanip: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    if isinstance(result, dict):
        if getattr(args, "json", False):
            print(json.dumps(result, indent=2))
        else:
            _print_human(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
