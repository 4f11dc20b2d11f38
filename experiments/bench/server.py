"""``comanip bench server``: does the server hold under many operators and participants?

Real servers (``comanip serve`` in subprocesses, each with its simulated lab, as fast as it can)
on loopback, two sites on one database (SQLite file, or a PostgreSQL cluster the bench starts
in a temporary directory; ``--database-url`` uses one you have), and ``clients`` simulated
users for ``seconds``:

* **operators** (a fifth of the clients, at least one per site): enrol a participant, record
  consent and demographics, read the session, write a note, start a practice trial (409 while
  their site's robot is busy: expected, counted), follow it, stop it after a moment, read the
  control status and the study's participant list, and start over;
* **participants** (the rest): each holds a participant link and reads its own view and its
  survey page, as a tablet does.

Every request's route (its path template), status and latency is kept. A monitor reads the
database every 20 ms and records the most trials running at once per site. After the run every
write the server acknowledged is looked for (participants, notes, trial attempts, and that no
trial is left running). Reported per database and per number of clients (``clients``: one run
each, on a fresh database): p50/p99 per route, the count of 5xx answers (503 included), lost
writes, and the most running trials per site (one at most is the rule).

**The E-STOP probe** (``estop_probe``): throughout the run the second site's E-STOP is pressed
every 0.5 s, by turns at its own listener and at its application route, and reset through the API
after each press, from a process of its own (as a pedal or a script presses it); each press is
timed to its answer (sent after the robot was told to stop, and after the latch's fsync), and the
server says how long after it read the request the robot was told (``stop_sent``: for the
listener until the control worker acknowledged; for the route after it began to run; which way
the listener's presses went: ``listener_via``), with
``--streams N`` live streams held open on that site (its operator's and its participants' links;
past the server's caps they are refused 429, counted in ``streams``). A press not answered, or
answered without the stop sent, is ``lost``: the run is then not ok.

**The anchor**, in the same run: after each project run, the same number of client threads, paced
the same way (operators back to back, participants with the same pauses), call a bare FastAPI app
(:mod:`experiments.bench.anchor`: one route, one SELECT by primary key on the same database through the
same engine settings, uvicorn as ``comanip serve`` runs it). Each route's p50 and p99 are also
given as a multiple of the anchor's (``p50_x_anchor``, ``p99_x_anchor``): what the project adds
over the floor of this machine, database and HTTP stack.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.queues
import random
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import httpx

from control.errors import ComanipError
from experiments.bench.anchor import ROUTE as ANCHOR_ROUTE
from experiments.localserver import ROOT, LocalServer, free_port

PASSWORD = "bench-server-password"
SITES = ("site-a", "site-b")
DEMOGRAPHICS = {
    "age": 30,
    "gender": "female",
    "handedness": "right",
    "field_of_study": "engineering",
    "robot_familiarity": 2,
}


class Recorder:
    """Latency and status per route, from every client thread."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: dict[str, list[float]] = defaultdict(list)
        self.statuses: dict[str, dict[int, int]] = defaultdict(lambda: defaultdict(int))
        self.errors: list[str] = []

    def call(self, http: httpx.Client, route: str, method: str, path: str, **kwargs: Any) -> httpx.Response | None:
        t0 = time.perf_counter()
        try:
            response = http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            with self.lock:
                self.statuses[route][0] += 1  # no answer at all
                self.errors.append(f"{route}: {type(exc).__name__}: {exc}")
            return None
        ms = (time.perf_counter() - t0) * 1000.0
        with self.lock:
            self.samples[route].append(ms)
            self.statuses[route][response.status_code] += 1
            if response.status_code >= 500 and len(self.errors) < 50:
                self.errors.append(f"{route}: {response.status_code} {response.text[:200]}")
        return response

    def report(self) -> dict[str, Any]:
        routes = {}
        for route in sorted(self.samples.keys() | self.statuses.keys()):
            ms = sorted(self.samples.get(route, []))
            routes[route] = {
                "requests": sum(self.statuses[route].values()),
                "p50_ms": statistics.median(ms) if ms else None,
                "p99_ms": ms[min(len(ms) - 1, int(0.99 * len(ms)))] if ms else None,
                "statuses": {str(k): v for k, v in sorted(self.statuses[route].items())},
            }
        return routes


class Writes:
    """What the server acknowledged (to be found afterwards)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.participants: list[tuple[str, int]] = []
        self.notes: list[tuple[str, int, int]] = []
        self.trials: list[tuple[str, int]] = []

    def add(self, kind: str, *row: Any) -> None:
        with self.lock:
            getattr(self, kind).append(tuple(row))


def _operator(
    rec: Recorder, writes: Writes, base: str, site: str, token: str, stop_at: float, rng: random.Random
) -> None:
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=60.0) as http:
        while time.monotonic() < stop_at:
            r = rec.call(http, "POST /api/studies/{key}/participants", "POST", "/api/studies/hri/participants")
            if r is None or r.status_code != 201:
                time.sleep(0.2)
                continue
            p = r.json()
            writes.add("participants", site, p["id"])
            sid = p["session_id"]
            rec.call(
                http,
                "POST /api/participants/{id}/consent",
                "POST",
                f"/api/participants/{p['id']}/consent",
                json={"version": "2024-01"},
            )
            rec.call(
                http,
                "POST /api/participants/{id}/demographics",
                "POST",
                f"/api/participants/{p['id']}/demographics",
                json=DEMOGRAPHICS,
            )
            rec.call(http, "GET /api/sessions/{id}", "GET", f"/api/sessions/{sid}")
            r = rec.call(
                http,
                "POST /api/sessions/{id}/notes",
                "POST",
                f"/api/sessions/{sid}/notes",
                json={"text": f"bench note {rng.random():.6f}"},
            )
            if r is not None and r.status_code in (200, 201):
                writes.add("notes", site, sid, r.json()["id"])
            r = rec.call(http, "POST /api/sessions/{id}/trials", "POST", f"/api/sessions/{sid}/trials", json={})
            if r is not None and r.status_code == 201:
                trial = r.json()
                writes.add("trials", site, trial["id"])
                t_end = time.monotonic() + rng.uniform(0.5, 2.0)
                state = "running"
                while state == "running" and time.monotonic() < t_end:
                    time.sleep(0.2)
                    r = rec.call(http, "GET /api/trials/{id}", "GET", f"/api/trials/{trial['id']}")
                    state = r.json()["state"] if r is not None and r.status_code == 200 else state
                if state == "running":
                    rec.call(
                        http,
                        "POST /api/trials/{id}/stop",
                        "POST",
                        f"/api/trials/{trial['id']}/stop",
                        json={"reason": "bench"},
                    )
            rec.call(http, "GET /api/control", "GET", "/api/control")
            rec.call(http, "GET /api/studies/{key}/participants", "GET", "/api/studies/hri/participants")


def _participant(rec: Recorder, base: str, link: str, stop_at: float, rng: random.Random) -> None:
    with httpx.Client(base_url=base, timeout=60.0) as http:
        while time.monotonic() < stop_at:
            rec.call(http, "GET /api/participant/{token}", "GET", f"/api/participant/{link}")
            rec.call(http, "GET /api/participant/{token}/survey", "GET", f"/api/participant/{link}/survey")
            time.sleep(rng.uniform(0.2, 1.0))


def _monitor(url: str, stop: threading.Event, most: dict[str, int]) -> None:
    from sqlalchemy import create_engine, text

    engine = create_engine(url)
    try:
        while not stop.is_set():
            with contextlib.suppress(Exception), engine.connect() as conn:
                for site, n in conn.execute(
                    text("SELECT site, COUNT(*) FROM trial_attempts WHERE state = 'running' GROUP BY site")
                ):
                    most[site] = max(most.get(site, 0), int(n))
            stop.wait(0.02)
    finally:
        engine.dispose()


def _lost(writes: Writes, base: str, token: str) -> dict[str, Any]:
    lost = {"participants": 0, "notes": 0, "trials": 0}
    left_running = 0
    with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {token}"}, timeout=60.0) as http:
        for _site, pid in writes.participants:
            if http.get(f"/api/participants/{pid}").status_code != 200:
                lost["participants"] += 1
        sessions: dict[int, set[int]] = {}
        for _site, sid, nid in writes.notes:
            if sid not in sessions:
                sessions[sid] = {n["id"] for n in http.get(f"/api/sessions/{sid}/notes").json()}
            lost["notes"] += nid not in sessions[sid]
        deadline = time.monotonic() + 30.0
        for _site, tid in writes.trials:
            r = http.get(f"/api/trials/{tid}")
            while r.status_code == 200 and r.json()["state"] == "running" and time.monotonic() < deadline:
                time.sleep(0.2)  # its stop was sent; the end is being stored
                r = http.get(f"/api/trials/{tid}")
            if r.status_code != 200:
                lost["trials"] += 1
            elif r.json()["state"] == "running":
                left_running += 1
    return {
        "lost_writes": lost,
        "acknowledged": {
            "participants": len(writes.participants),
            "notes": len(writes.notes),
            "trials": len(writes.trials),
        },
        "trials_left_running": left_running,
    }


def run_one(url: str, clients: int, seconds: float, root: Path, seed: int, streams: int = 0) -> dict[str, Any]:
    servers = [
        LocalServer(root / site, password=PASSWORD, realtime=False, viser=False, database_url=url, site=site)
        for site in SITES
    ]
    for server in servers:
        server.start()
    try:
        tokens = [server.token() for server in servers]
        n_ops = min(clients, max(len(SITES), clients // 5))
        n_part = max(0, clients - n_ops)
        # The participants' links, from enrolments made before the clock starts.
        links = []
        enrolled: list[int] = []
        for i in range(n_part):
            server, token = servers[i % len(servers)], tokens[i % len(servers)]
            p = server.api("POST", "/api/studies/hri/participants", token=token)
            enrolled.append(int(p["id"]))
            links.append((server.url, server.api("GET", f"/api/participants/{p['id']}/link", token=token)["token"]))
        rec, writes = Recorder(), Writes()
        most: dict[str, int] = {}
        stop = threading.Event()
        monitor = threading.Thread(target=_monitor, args=(url, stop, most), daemon=True)
        monitor.start()
        # The E-STOP probe's site carries every live stream asked for: the operator's console
        # streams and each participant link's, round-robin, as many as ``streams`` (past the
        # server's caps they are refused 429, and counted).
        probed, probe_token = servers[-1], tokens[-1]
        stream_paths: list[tuple[str, dict[str, str]]] = []
        probe_links = [link for base, link in links if base == probed.url]
        for i in range(streams):
            if probe_links and i % 2:
                stream_paths.append((f"/api/participant/{probe_links[(i // 2) % len(probe_links)]}/live", {}))
            else:
                stream_paths.append(("/api/live", {"Authorization": f"Bearer {probe_token}"}))
        stream_counts: dict[str, int] = {}
        streamer = threading.Thread(target=_streams, args=(probed.url, stream_paths, stop, stream_counts), daemon=True)
        if stream_paths:
            streamer.start()
        stop_at = time.monotonic() + seconds
        # The probe presses from a process of its own, as a pedal or a script would: timed in this
        # process, its presses would wait on the clients' threads here.
        listener_url = probed.api("GET", "/api/control", token=probe_token)["estop_url"]
        probe_out: multiprocessing.queues.Queue[dict[str, Any]] = multiprocessing.get_context("spawn").Queue()
        prober = multiprocessing.get_context("spawn").Process(
            target=_estop_probe, args=(listener_url, probed.url, probe_token, stop_at, probe_out), daemon=True
        )
        prober.start()
        threads = [
            threading.Thread(
                target=_operator,
                args=(
                    rec,
                    writes,
                    servers[i % len(servers)].url,
                    SITES[i % len(SITES)],
                    tokens[i % len(servers)],
                    stop_at,
                    random.Random(seed * 1000 + i),
                ),
                daemon=True,
            )
            for i in range(n_ops)
        ]
        threads += [
            threading.Thread(
                target=_participant,
                args=(rec, base, link, stop_at, random.Random(seed * 1000 + n_ops + i)),
                daemon=True,
            )
            for i, (base, link) in enumerate(links)
        ]
        t0 = time.monotonic()
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        estop: dict[str, Any] = probe_out.get(timeout=120.0)
        prober.join(timeout=30.0)
        elapsed = time.monotonic() - t0
        found = _lost(writes, servers[0].url, tokens[0])
        stop.set()
        monitor.join()
        if stream_paths:
            streamer.join(timeout=10.0)
        routes = rec.report()
        ids = enrolled + [pid for _site, pid in writes.participants]
        anchor = _anchor(url, n_ops, n_part, seconds, ids or [1], root, seed)
        for route in routes.values():
            for q in ("p50", "p99"):
                mine, floor = route[f"{q}_ms"], anchor[f"{q}_ms"]
                route[f"{q}_x_anchor"] = mine / floor if mine is not None and floor else None
        fivexx = sum(n for r in routes.values() for code, n in r["statuses"].items() if int(code) >= 500)
        no_answer = sum(r["statuses"].get("0", 0) for r in routes.values())
        return {
            "operators": n_ops,
            "participants": n_part,
            "seconds": elapsed,
            "requests": sum(r["requests"] for r in routes.values()),
            "requests_per_s": sum(r["requests"] for r in routes.values()) / elapsed,
            "server_errors_5xx": fivexx,
            "no_answer": no_answer,
            "errors": rec.errors[:10],
            **found,
            "most_running_trials_per_site": {site: most.get(site, 0) for site in SITES},
            "one_running_trial_per_site": all(most.get(site, 0) <= 1 for site in SITES),
            "estop_probe": {"site": SITES[-1], "streams_asked": streams, "streams": stream_counts, **estop},
            "routes": routes,
            "anchor": anchor,
        }
    finally:
        for server in servers:
            server.stop()


def _streams(base: str, paths: list[tuple[str, dict[str, str]]], stop: threading.Event, counts: dict[str, int]) -> None:
    """Open every stream in ``paths`` at once and read them until ``stop`` (one thread, asyncio)."""
    import asyncio

    async def one(client: httpx.AsyncClient, path: str, headers: dict[str, str]) -> None:
        try:
            async with client.stream("GET", base + path, headers=headers) as response:
                key = "open" if response.status_code == 200 else f"refused_{response.status_code}"
                counts[key] = counts.get(key, 0) + 1
                if response.status_code != 200:
                    return
                async for _line in response.aiter_lines():
                    counts["lines"] = counts.get("lines", 0) + 1
                    if stop.is_set():
                        return
        except (httpx.HTTPError, OSError):
            counts["failed"] = counts.get("failed", 0) + 1

    async def main() -> None:
        limits = httpx.Limits(max_connections=len(paths) + 10, max_keepalive_connections=0)
        async with httpx.AsyncClient(timeout=httpx.Timeout(10.0, read=None), limits=limits) as client:
            tasks = [asyncio.create_task(one(client, path, headers)) for path, headers in paths]
            while not stop.is_set():
                await asyncio.sleep(0.1)
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    asyncio.run(main())


def _estop_probe(listener: str, base_url: str, token: str, stop_at: float, out: Any) -> None:
    """Press E-STOP every 0.5 s, by turns at the server's own E-STOP listener and at its
    application route, reset it after each press (through the API, as an operator does), and
    time each press to its answer (the answer comes after the robot was told to stop). Runs in
    a process of its own; puts its summary on ``out`` (``stop_at``: ``time.monotonic()``, the
    same clock in every process)."""
    times: dict[str, list[float]] = {"listener": [], "route": []}
    # The server's own measure: for the listener, request read to the control process's
    # acknowledgement (``stop_ms``); for the route, route running to the stop sent (``stop_sent_ms``).
    sent: dict[str, list[float]] = {"listener": [], "route": []}
    lost = 0
    via: list[Any] = []  # which way each listener press reached the robot
    with httpx.Client(timeout=30.0) as http:
        n = 0
        # Each way at least once, even when the run's time was up before this process had
        # started (a loaded machine can take seconds to start it).
        while time.monotonic() < stop_at or n < 2:
            path = "listener" if n % 2 == 0 else "route"
            url = listener if path == "listener" else base_url + "/api/control/estop"
            t0 = time.perf_counter()
            answer: dict[str, Any] = {}
            try:
                response = http.post(
                    url, content=b'{"reason": "bench probe"}', headers={"Content-Type": "application/json"}
                )
                answer = response.json()
                ok = response.status_code in (200, 429) and answer.get("sent") is True
            except (httpx.HTTPError, ValueError):
                ok = False
            elapsed = time.perf_counter() - t0
            if ok:
                times[path].append(elapsed)
                if path == "listener":
                    via.append(answer.get("via"))
                told = answer.get("stop_ms", answer.get("stop_sent_ms"))
                if isinstance(told, int | float):
                    sent[path].append(told / 1000.0)
            else:
                lost += 1
            with contextlib.suppress(httpx.HTTPError):
                http.post(
                    base_url + "/api/control/estop/reset",
                    json={"reason": "bench probe: reset"},
                    headers={"Authorization": f"Bearer {token}"},
                    timeout=10.0,
                )
            n += 1
            time.sleep(0.5)

    def summary(values: list[float]) -> dict[str, Any]:
        if not values:
            return {"presses": 0}
        ms = sorted(1000.0 * v for v in values)
        return {
            "presses": len(ms),
            "p50_ms": round(ms[len(ms) // 2], 2),
            "p99_ms": round(ms[min(len(ms) - 1, int(0.99 * len(ms)))], 2),
            "max_ms": round(ms[-1], 2),
        }

    vias = sorted({str(v) for v in via})
    out.put(
        {
            "listener": summary(times["listener"]),
            "route": summary(times["route"]),
            "stop_sent": {path: summary(values) for path, values in sent.items()},
            "listener_via": vias,
            "lost": lost,
        }
    )


def _clean(r: dict[str, Any]) -> bool:
    served = (
        r["server_errors_5xx"] == 0
        and r["no_answer"] == 0
        and not r["anchor"]["errors"]
        and r["estop_probe"].get("lost", 0) == 0
    )
    return (
        served
        and not any(r["lost_writes"].values())
        and r["trials_left_running"] == 0
        and bool(r["one_running_trial_per_site"])
    )


def _anchor(url: str, n_ops: int, n_part: int, seconds: float, ids: list[int], root: Path, seed: int) -> dict[str, Any]:
    """The bare-FastAPI anchor on the same database, with the project run's clients and pacing."""
    port = free_port()
    log = root / "anchor.log"
    with log.open("ab") as out:
        process = subprocess.Popen(
            [sys.executable, "-m", "experiments.bench.anchor", "--port", str(port), "--database-url", url],
            cwd=ROOT,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60.0
        while True:
            if process.poll() is not None:
                raise ComanipError(f"the anchor app exited: {log.read_text()[-2000:]}")
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"{base}/anchor/health", timeout=2.0).status_code == 200:
                    break
            if time.monotonic() > deadline:
                raise ComanipError("the anchor app did not start within 60 s")
            time.sleep(0.1)
        rec = Recorder()
        stop_at = time.monotonic() + seconds

        def client(i: int, paced: bool) -> None:
            rng = random.Random(seed * 1000 + i)
            with httpx.Client(base_url=base, timeout=60.0) as http:
                while time.monotonic() < stop_at:
                    for _ in range(2 if paced else 1):
                        rec.call(http, ANCHOR_ROUTE, "GET", f"/anchor/participants/{rng.choice(ids)}")
                    if paced:
                        time.sleep(rng.uniform(0.2, 1.0))

        threads = [threading.Thread(target=client, args=(i, i >= n_ops), daemon=True) for i in range(n_ops + n_part)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        route = rec.report()[ANCHOR_ROUTE]
        return {"route": ANCHOR_ROUTE, **route, "errors": rec.errors[:5]}
    finally:
        process.terminate()
        try:
            process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def bench_server(
    clients: int | tuple[int, ...] = (1, 10, 50),
    seconds: float = 60.0,
    databases: tuple[str, ...] = ("sqlite", "postgresql"),
    database_url: str | None = None,
    seed: int = 0,
    streams: int = 0,
) -> dict[str, Any]:
    """One run per database and per client count (each on a fresh database), each with its anchor.

    ``database_url`` (PostgreSQL) is used as it is for a single client count; with several, the
    bench needs a fresh database for each and starts its own cluster instead."""
    levels = (clients,) if isinstance(clients, int) else tuple(clients)
    if not levels or any(n < 1 for n in levels):
        raise ComanipError("--clients must be one or more positive numbers (e.g. 1,10,50)")
    if seconds <= 0:
        raise ComanipError("--seconds must be positive")
    if database_url is not None and len(levels) > 1:
        raise ComanipError("--database-url takes one --clients number (each run needs an empty database)")
    out: dict[str, Any] = {"clients": list(levels), "sites": list(SITES), "databases": {}}
    with tempfile.TemporaryDirectory(prefix="comanip-bench-server-") as tmp:
        root = Path(tmp)
        for db in databases:
            runs: dict[str, Any] = {}
            if db == "sqlite":
                for n in levels:
                    where = root / f"sqlite-{n}"
                    where.mkdir()
                    runs[str(n)] = run_one(f"sqlite:///{where / 'comanip.sqlite3'}", n, seconds, where, seed, streams)
            elif database_url is not None:
                where = root / "postgresql"
                where.mkdir()
                runs[str(levels[0])] = run_one(database_url, levels[0], seconds, where, seed, streams)
            else:
                from server.core.pgtemp import PostgresServer

                with PostgresServer() as pg:
                    for n in levels:
                        where = root / f"postgresql-{n}"
                        where.mkdir()
                        runs[str(n)] = run_one(pg.new_database(), n, seconds, where, seed, streams)
            out["databases"][db] = runs
    results = [r for runs in out["databases"].values() for r in runs.values()]
    out["ok"] = all(_clean(r) for r in results)
    return out
