"""One participant's whole session through the REST API, with the Python client.

Start a server (``make run``, or ``.venv/bin/comanip serve --fast`` for trials as fast as the
simulation goes), then::

    .venv/bin/python experiments/examples/one_session.py --url http://127.0.0.1:8000

It signs in as ``admin`` (the password from ``--password``, ``COMANIP_ADMIN_PASSWORD`` or the
server's ``data/admin_password``), enrols a participant in the study (``--study``, the paper's
HRI study by default), records consent and demographics, runs one practice trial with each
controller, every scheduled trial (an attempt that does not complete is run again until the
study's attempt limit excludes the trial), answers both surveys with one value for every
statement (``--answer``), and ends the session. It prints one line per attempt and, with
``--json``, the study's outcome counts at the end.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from server.client import ComanipClient, SessionView

DEMOGRAPHICS = {
    "age": 30,
    "gender": "female",
    "handedness": "right",
    "field_of_study": "mechanical engineering",
    "robot_familiarity": 2,
}


def run_session(api: ComanipClient, study: str, *, answer: int = 4, say: Any = print) -> SessionView:
    """Run one new participant's session of ``study`` to its end; answers the session's view."""
    p = api.enrol(study)
    sid = p["session_id"]
    say(f"enrolled {p['code']} (session {sid})")
    api.consent(p["id"], "2024-01")
    api.demographics(p["id"], **DEMOGRAPHICS)
    token = api.link(p["id"])
    while True:
        s = api.session(sid)
        state = s["state"]
        if state == "complete":
            return s
        if state.startswith("competency_"):
            t = api.wait_trial(api.start_trial(sid, task="translation", direction="left")["id"])
            say(f"practice {t['trial_key']}: {t['state']} ({t['reason']})")
            api.advance(sid, s["next"])
        elif state.startswith("block_"):
            if s["can_advance"]:
                api.advance(sid, s["next"])
                continue
            t = api.wait_trial(api.start_trial(sid)["id"])
            m = t["metrics"] or {}
            say(
                f"trial {t['trial_key']}: {t['state']} ({t['reason']}); completion time {m.get('completion_time_s')}, "
                f"MJE {m.get('mje')}, MTM {m.get('mtm')}"
            )
        elif state.startswith("survey_"):
            form = api.participant_survey(token)
            answers = {item["id"]: answer for item in form["instrument"]["items"]}
            api.submit_survey(sid, form["survey_index"], answers)  # the session moves on by itself
            say(f"survey {form['survey_index']} about partner {form['label']}: answered")
        else:
            api.advance(sid, s["next"])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the server")
    parser.add_argument("--study", default="hri", help="the study's key")
    parser.add_argument(
        "--password", default=None, help="admin's password (default: COMANIP_ADMIN_PASSWORD or data/admin_password)"
    )
    parser.add_argument(
        "--answer", type=int, default=4, choices=range(1, 6), help="the answer to every survey statement (1-5)"
    )
    parser.add_argument("--json", action="store_true", help="print the study's outcome counts as JSON at the end")
    args = parser.parse_args(argv)
    password = (
        args.password or os.environ.get("COMANIP_ADMIN_PASSWORD") or Path("data/admin_password").read_text().strip()
    )
    with ComanipClient(args.url, timeout_s=120.0) as api:
        api.login("admin", password)
        run_session(api, args.study, answer=args.answer)
        if args.json:
            print(json.dumps(api.results(args.study)["outcomes"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
