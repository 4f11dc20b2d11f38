"""``comanip report STUDY --out DIR``: one HTML page with every table of the analysis and PNG
plots (trajectories against the MJ reference over normalised time, metric distributions, torque
patterns of the first 4 s, survey bars), plus ``trials.csv``: each analysed trial with its key,
data file, checksum and metrics, so that every number in the report can be traced to its trials.
"""

from __future__ import annotations

import csv
import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from server.analysis import study as study_analysis
from server.analysis.metrics import mj_shape
from server.analysis.series import AnalysisError, TrialSeries, from_trial_file
from server.analysis.triggers import DIRECTION_GROUP, TorqueTrace, trace
from server.crud.export import csv_row

COLOURS = ("#1f5fa8", "#f08c28", "#1a7f37", "#8c50b4", "#b42318")
CSS = """
body { font-family: system-ui, sans-serif; margin: 1.5rem auto; max-width: 1100px; color: #1d2328; }
table { border-collapse: collapse; margin: 0.5rem 0 1.2rem; font-size: 0.85rem; display: block; overflow-x: auto; }
th, td { border: 1px solid #d5dbe0; padding: 0.25rem 0.45rem; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #f2f4f6; }
.muted { color: #5b6670; }
img { max-width: 100%; border: 1px solid #d5dbe0; margin: 0.4rem 0 1rem; }
"""


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.{digits}g}" if abs(value) >= 1000 or abs(value) < 0.01 else f"{value:.{digits}f}"
    return html.escape(str(value))


def _ms(d: dict[str, Any] | None) -> str:
    if not d or not d.get("n"):
        return "–"
    return (
        f"{_fmt(d['mean'])} ± {_fmt(d['std'])} (n={d['n']})"
        if d.get("std") is not None
        else f"{_fmt(d['mean'])} (n={d['n']})"
    )


def _table(head: list[str], rows: list[list[str]]) -> str:
    h = "".join(f"<th>{html.escape(c)}</th>" for c in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _series(rows: list[dict[str, Any]]) -> list[tuple[dict[str, Any], TrialSeries]]:
    out = []
    for row in rows:
        if not row.get("trial_file"):
            continue
        try:
            out.append((row, from_trial_file(row["trial_file"])))
        except AnalysisError:
            continue
    return out


def _plots(
    analysis: dict[str, Any], loaded: list[tuple[dict[str, Any], TrialSeries]], out: Path
) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made: list[tuple[str, str]] = []
    conditions = analysis["conditions"]
    colour = {c: COLOURS[i % len(COLOURS)] for i, c in enumerate(conditions)}
    # Trajectories against MJ over normalised time (Figs. negmj / neg9).
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, task in zip(axes, study_analysis.TASKS, strict=True):
        shown = 0
        for row, s in loaded:
            if s.task != task or row.get("t_start_s") is None:
                continue
            main = s.main
            span = float(main[-1] - main[0])
            # Eq. calc_min_jerk's normalised time over the task's window (server/analysis/metrics.py)
            t_hat = (s.t - row["t_start_s"]) / (row["t_end_s"] - row["t_start_s"])
            sel = (t_hat >= -0.1) & (t_hat <= 1.2)
            ax.plot(
                t_hat[sel],
                ((main - main[0]) / span)[sel],
                color=colour.get(row["condition"], "#999"),
                alpha=0.45,
                linewidth=0.9,
            )
            shown += 1
        grid = np.linspace(0, 1, 101)
        ax.plot(grid, mj_shape(grid), color="black", linewidth=2.2, label="minimum jerk")
        ax.set_title(f"{task} ({shown} trials)")
        ax.set_xlabel("normalised time (t - t0) / (tf - t0)")
        ax.set_ylabel("fraction of the start-to-end distance")
        ax.grid(alpha=0.3)
    handles = [plt.Line2D([], [], color=colour[c], label=c) for c in conditions] + [
        plt.Line2D([], [], color="black", label="minimum jerk")
    ]
    axes[0].legend(handles=handles, fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "trajectories.png", dpi=100)
    plt.close(fig)
    made.append(("trajectories.png", "Trajectories over normalised time against the MJ reference"))
    # Metric distributions.
    metrics = study_analysis.TABLE_METRICS
    fig, axes = plt.subplots(len(study_analysis.TASKS), len(metrics), figsize=(14, 5.5))
    for i, task in enumerate(study_analysis.TASKS):
        for j, m in enumerate(metrics):
            ax = axes[i][j]
            data = [
                [
                    r[m]
                    for r in analysis["trials"]
                    if r["task"] == task and r["condition"] == c and isinstance(r.get(m), (int, float))
                ]
                for c in conditions
            ]
            if any(data):
                ax.boxplot([d or [math.nan] for d in data], tick_labels=conditions)
            ax.set_title(f"{task}: {m}", fontsize=8)
            ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(out / "distributions.png", dpi=90)
    plt.close(fig)
    made.append(("distributions.png", "Distributions of the table metrics per condition"))
    # Torque patterns, first 4 s.
    traces: list[TorqueTrace] = []
    for row, s in loaded:
        if (s.task, row.get("direction")) in DIRECTION_GROUP and s.wrench is not None:
            try:
                traces.append(trace(s, row["direction"], trial=row["trial_key"]))
            except AnalysisError:
                continue
    if traces:
        from server.analysis.triggers import analyse, plot

        plot(analyse(traces), traces, out / "torques.png")
        made.append(
            ("torques.png", "z- and x-torque over the first 4 s per task direction (dashed: trials, bold: means)")
        )
    # Survey bars.
    if analysis["surveys"]:
        labels = analysis["survey_labels"]
        fig, ax = plt.subplots(figsize=(10, 4))
        items = [s["item"] for s in analysis["surveys"]]
        width = 0.8 / max(1, len(labels))
        for k, label in enumerate(labels):
            means = [s[label]["mean"] if s[label]["mean"] is not None else 0.0 for s in analysis["surveys"]]
            ax.bar(
                np.arange(len(items)) + k * width,
                means,
                width,
                label=f"{label} ({analysis['labels'].get(label, '?')})",
                color=COLOURS[k % len(COLOURS)],
            )
        ax.set_xticks(np.arange(len(items)) + width * (len(labels) - 1) / 2, items, rotation=40, ha="right", fontsize=8)
        ax.set_ylim(0, 5)
        ax.set_ylabel("mean rating (1-5)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "survey.png", dpi=100)
        plt.close(fig)
        made.append(("survey.png", "Survey: mean rating per statement and controller"))
    return made


def write_report(analysis: dict[str, Any], out_dir: str | Path, *, title: str) -> dict[str, Any]:
    """Write ``index.html``, ``trials.csv``, ``analysis.json`` and the plots into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = analysis["trials"]
    loaded = _series(rows)
    plots = _plots(analysis, loaded, out)
    columns = [
        "trial_key",
        "participant",
        "label",
        "controller",
        "condition",
        "task",
        "direction",
        "trial_file",
        "checksum",
        *study_analysis.TABLE_METRICS,
        *study_analysis.EXTRA_METRICS,
        "not_computable",
    ]
    with (out / "trials.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        for r in rows:
            writer.writerow(csv_row({**r, "not_computable": json.dumps(r.get("not_computable") or {})}))
    (out / "analysis.json").write_text(json.dumps(analysis, indent=1, default=str))
    conditions = analysis["conditions"]
    metrics = [*study_analysis.TABLE_METRICS, *study_analysis.EXTRA_METRICS]
    intro = (
        f"{len(rows)} analysed trials ({len(loaded)} with their data file). Every row of these tables is computed "
        "from the trials listed in <a href='trials.csv'>trials.csv</a> (key, file, SHA-256, metrics)."
    )
    parts = [f"<h1>{html.escape(title)}</h1>", f"<p class='muted'>{intro}</p>"]
    outcomes = analysis.get("outcomes")
    if outcomes:
        # Failures beside the means: every attempt's outcome, and the trials never completed.
        parts.append("<h2>Attempts and their outcomes (every attempt counts)</h2>")
        keys = (
            "attempts",
            "completed",
            "timed_out",
            "aborted",
            "invalid",
            "excluded",
            "never_completed",
            "practice_attempts",
            "practice_completed",
            "analysed_trials",
        )
        table_rows = [
            [_fmt(c), _fmt(t), *[_fmt(cell.get(k)) for k in keys]]
            for c, by_task in outcomes.items()
            for t, cell in by_task.items()
        ]
        parts.append(_table(["condition", "task", *[k.replace("_", " ") for k in keys]], table_rows))
        reads = [
            (c, t, cell["follower_reads"])
            for c, by_task in outcomes.items()
            for t, cell in by_task.items()
            if cell.get("follower_reads")
        ]
        if reads:
            # How an Algorithm 1 follower (EVIC) read the leader, over every attempt.
            parts.append("<h2>How the follower read the leader (Algorithm 1's modes, every attempt)</h2>")
            shares = ("task_mode", "other_motion", "stopped")
            read_rows = [
                [
                    _fmt(c),
                    _fmt(t),
                    _fmt(r["attempts"]),
                    *[_fmt(r["share_of_time"][k]) for k in shares],
                    _fmt(r["switches_per_attempt"]),
                    _fmt(r["first_motion_right"]),
                ]
                for c, t, r in reads
            ]
            parts.append(
                _table(
                    [
                        "condition",
                        "task",
                        "attempts",
                        "share of time in the task's mode",
                        "in another motion",
                        "stopped",
                        "mode switches per attempt",
                        "first motion right",
                    ],
                    read_rows,
                )
            )
    if analysis.get("findings"):
        parts.append("<h2>The paper's findings, as the virtual study finds them</h2>")
        verdict = {True: "reproduced", False: "not reproduced", None: "cannot tell"}
        rows = []
        for f in analysis["findings"]:
            judged = (
                f"{f['checks_held']} of {f['checks_judged']} held ({f['checks_total']} checks)"
                if "checks_total" in f
                else ""
            )
            rows.append([_fmt(f["finding"]), _fmt(f.get("source")), verdict[f.get("reproduced")], judged])
        parts.append(_table(["finding", "source", "verdict", "checks judged"], rows))
    parts.append("<h2>Mean and standard deviation per condition (Table avg_std)</h2>")
    parts.append(
        _table(
            ["condition", "task", *metrics],
            [[_fmt(r["condition"]), _fmt(r["task"]), *[_ms(r[m]) for m in metrics]] for r in analysis["avg_std"]],
        )
    )
    parts.append(
        "<h2>Controllers and human-human dyads</h2><p class='muted'>Human references: "
        f"{html.escape(analysis['references'])}.</p>"
    )
    parts.append(
        _table(
            ["task", "metric", *conditions, "HHI blind", "HHI sighted"],
            [
                [
                    r["task"],
                    r["metric"],
                    *[_ms(r.get(c)) for c in conditions],
                    _ms(r["hhi_blind"]),
                    _ms(r["hhi_sighted"]),
                ]
                for r in analysis["versus_humans"]
            ],
        )
    )
    parts.append(
        "<h2>Significance (the paper's: unpaired two-sided t-tests over the analysed trials; Cohen's d with "
        "Sawilowsky's labels; Wilcoxon rank-sum; and, between the controllers, the within-subject paired t-test on "
        "participants' means, which holds its alpha when participants differ in how they respond)</h2>"
    )
    sig_rows = []
    for r in analysis["significance"]:
        rank = r.get("ranksum") or {}
        paired = r.get("paired") or {}
        sig_rows.append(
            [
                r["task"],
                r["metric"],
                f"{html.escape(str(r['a']))} vs {html.escape(str(r['b']))}",
                f"{r['n_a']}/{r['n_b']}",
                _fmt(r.get("t")),
                _fmt(r.get("p")),
                _fmt(r.get("d")),
                _fmt(r.get("effect")),
                _fmt(rank.get("p")),
                _fmt(paired.get("n_pairs")),
                _fmt(paired.get("p")),
                _fmt(paired.get("d")),
            ]
        )
    parts.append(
        _table(
            [
                "task",
                "metric",
                "comparison",
                "n",
                "t",
                "p",
                "d",
                "effect",
                "rank-sum p",
                "pairs",
                "paired p",
                "paired d_z",
            ],
            sig_rows,
        )
    )
    for task, corr in analysis["correlations"].items():
        ms = corr["metrics"]
        parts.append(f"<h2>Pearson correlation, {task} (Tables trans / rot)</h2>")
        parts.append(
            _table(
                ["", *ms],
                [
                    [
                        a,
                        *[
                            (_fmt(corr["r"].get(f"{a}|{b}"), 2) + f" (n={corr['n'].get(f'{a}|{b}')})") if j > i else "–"
                            for j, b in enumerate(ms)
                        ],
                    ]
                    for i, a in enumerate(ms)
                ],
            )
        )
    if analysis["surveys"]:
        labels = analysis["survey_labels"]
        parts.append("<h2>Survey (mean ± std per statement; t-test between the controllers)</h2>")
        parts.append(
            _table(
                ["statement", *[f"{lb} ({analysis['labels'].get(lb, '?')})" for lb in labels], "p", "d"],
                [
                    [
                        s["item"],
                        *[_ms(s[lb]) for lb in labels],
                        _fmt((s.get("ttest") or {}).get("p")),
                        _fmt((s.get("ttest") or {}).get("d")),
                    ]
                    for s in analysis["surveys"]
                ],
            )
        )
    for name, caption in plots:
        parts.append(f"<h2>{html.escape(caption)}</h2><img src='{name}' alt='{html.escape(caption)}'>")
    (out / "report.css").write_text(CSS)
    page = (
        f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title><link "
        f"rel='stylesheet' href='report.css'></head><body>{''.join(parts)}</body></html>"
    )
    (out / "index.html").write_text(page)
    return {
        "out": str(out),
        "html": str(out / "index.html"),
        "trials": len(rows),
        "trials_with_data": len(loaded),
        "plots": [p for p, _ in plots],
    }
