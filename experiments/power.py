"""``comanip power``: how many participants a study needs to find a difference, from virtual studies.

    comanip power --comparison evic-vs-nnpc:mtm:translation --participants 8,12,16,24,32 --replicates 20 --json

A **comparison** is ``A-vs-B:METRIC:TASK``: two of the study's conditions (its controllers, e.g.
``evic``, ``nnpc``) or a condition and a human-human reference (``hhi_blind``, ``hhi_sighted``:
the bundled reference of the paper's dyads, or ``--reference``), one of Table avg_std's metrics
(``mje``, ``completion_time_s``, ``avg_lateral_velocity``, ``avg_angular_velocity``, ``mtm``) and
a task type (``translation``, ``rotation``). The test (``--test``, at ``--alpha``, 0.05):

* ``paired`` (default): the within-subject paired two-sided t-test on each participant's mean
  under A and under B. The design is within-subject (every participant meets both controllers),
  so a participant's trials are not independent of one another: when participants differ in how
  they respond to a controller, the paper's test below finds a difference that is not there
  more often than its alpha says (2-4 times as often, by how much they differ), and the paired
  test does not (tests/server/test_power.py measures both on synthetic studies whose answer is
  known). Its effect size is Cohen's d_z (the mean difference over its standard deviation).
* ``paper``: the study analysis's, as the paper ran it (:func:`server.analysis.study.tables`: an
  unpaired two-sided t-test over the analysed trials, the last two of each type per participant
  and controller). Against a human-human reference, known by its summary only, this test is the
  one there is.

``--null`` swaps each participant's two conditions at random (labels permuted within
participants): there is then no true difference, and the share of replicates that find one is
the configuration's false-positive rate (it should be near alpha).

For each number of participants N and each of ``--replicates`` replicates it forms a study of N
simulated participants, applies the test and records whether it finds the difference (p < alpha)
and the effect size (Cohen's d, A minus B). Reported per N: the **power** (the share of replicates
that find it, with its 95 % Wilson interval; replicates in which the test is not computable are
counted beside it, not in it), the effect sizes' distribution, and the median p. A plot of both
(``power.png``) and a page (``power.html``) go to ``--out``.

How the replicates are formed:

* **Pool (default).** One virtual study of ``--pool-participants`` simulated participants (the
  largest N by default; or an earlier run's directory, ``--pool DIR``) is the simulated
  population; each replicate draws its N participants from it at random *with replacement* (a
  bootstrap of that population). This costs one virtual study in all. It is the standard
  simulation-based power estimate; its caveat is that replicates share participants and the
  pool's own chance difference, which it takes for the truth: for N near the pool's size it
  overstates the power (and a ``--null`` rate), and the result says so in ``warnings`` when N
  is more than half the pool. A pool several times the largest N reduces it; ``--fresh`` has
  none of it. The bootstrap's interval counts its replicates only; how well the pool itself
  knows the truth is in ``pool_model`` (the paired test): the pool's participants' differences
  taken as normal, the power at each N from the noncentral t at the pool's d_z, and its 95 %
  interval from d_z's exact interval (:func:`pool_model`). On synthetic pools of 16 whose true
  power is known, that interval held it in 95 % of pools, the bootstrap's in 23-47 %
  (tests/server/test_power.py). ``warnings`` says when the pool cannot tell the power within
  0.5 at some N.
* **Fresh** (``--fresh``). Each replicate is its own virtual study of N new participants (seeds
  from ``--seed``, N and the replicate): no shared participants, at the cost of one virtual study
  per (N, replicate).

The simulated participants are the instrument here: what the power says is what a study would
find *if real participants behaved like the people model* (control/humans/); the model is
calibrated to the paper's human-human data only (``comanip calibrate``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from control.errors import ComanipError
from server.analysis import stats
from server.analysis import study as study_analysis

REFERENCES = ("hhi_blind", "hhi_sighted")


@dataclass(frozen=True)
class Comparison:
    a: str
    b: str
    metric: str
    task: str

    def __str__(self) -> str:
        return f"{self.a}-vs-{self.b}:{self.metric}:{self.task}"


def parse_comparison(text: str) -> Comparison:
    """``A-vs-B:METRIC:TASK`` (see the module docstring); a clear error naming the bad part."""
    parts = text.split(":")
    if len(parts) != 3 or "-vs-" not in parts[0]:
        raise ComanipError(f"--comparison {text!r}: expected A-vs-B:METRIC:TASK, e.g. evic-vs-nnpc:mtm:translation")
    a, b = parts[0].split("-vs-", 1)
    metric, task = parts[1], parts[2]
    if not a or not b or a == b:
        raise ComanipError(f"--comparison {text!r}: two different conditions are needed on either side of -vs-")
    if a in REFERENCES:
        raise ComanipError(f"--comparison {text!r}: a reference ({a}) can only be the second side (B)")
    if metric not in study_analysis.TABLE_METRICS:
        raise ComanipError(
            f"--comparison {text!r}: unknown metric {metric!r}; expected one of "
            f"{', '.join(study_analysis.TABLE_METRICS)}"
        )
    if task not in study_analysis.TASKS:
        raise ComanipError(
            f"--comparison {text!r}: unknown task {task!r}; expected one of {', '.join(study_analysis.TASKS)}"
        )
    return Comparison(a, b, metric, task)


def read_pool(directory: str | Path) -> list[list[dict[str, Any]]]:
    """Each finished participant's analysed trial rows from a virtual study's directory."""
    folder = Path(directory) / "participants"
    files = sorted(folder.glob("*.json"))
    if not files:
        raise ComanipError(
            f"--pool {directory}: no participants/*.json there (the --out of a comanip virtual-study run)"
        )
    return [list(json.loads(f.read_text())["rows"]) for f in files]


TESTS = ("paired", "paper")


def apply_test(
    comparison: Comparison, rows: list[dict[str, Any]], refs: dict[str, Any], test: str = "paired"
) -> dict[str, Any]:
    """The comparison's test on these rows (p, Cohen's d, group sizes): ``paired``, the
    within-subject paired t-test on participants' means; ``paper``, the study analysis's (the
    paper's) unpaired t-test over the analysed trials. Against a human-human reference, known
    by its summary only, the paper's."""
    c = comparison
    mine = [r for r in rows if r.get("task") == c.task]
    xa = [r.get(c.metric) for r in mine if r.get("condition") == c.a]
    if c.b in REFERENCES:
        ref = refs.get(c.b.removeprefix("hhi_"), {}).get(c.task, {}).get(c.metric)
        if not ref:
            raise ComanipError(f"the reference has no {c.b} {c.task} {c.metric}")
        return stats.ttest_from_stats(stats.describe(xa), ref)
    if test == "paired":
        result = stats.paired_ttest(stats.participant_means(mine, c.metric, c.a, c.b))
        return {**result, "n_a": result["n_pairs"], "n_b": result["n_pairs"]}
    xb = [r.get(c.metric) for r in mine if r.get("condition") == c.b]
    return stats.ttest(xa, xb)


def swapped_at_random(
    people: list[list[dict[str, Any]]], a: str, b: str, rng: np.random.Generator
) -> list[list[dict[str, Any]]]:
    """``--null``: each participant's rows with its conditions ``a`` and ``b`` swapped with
    probability one half (the labels permuted within participants): whatever the conditions
    do, the comparison then has no true difference."""
    out = []
    for rows in people:
        if rng.random() < 0.5:
            rows = [
                {
                    **r,
                    "condition": b if r.get("condition") == a else a if r.get("condition") == b else r.get("condition"),
                }
                for r in rows
            ]
        out.append(rows)
    return out


def _drawn(people: list[list[dict[str, Any]]], chosen: np.ndarray) -> list[dict[str, Any]]:
    """The rows of the participants drawn (with replacement), each draw a participant of its own."""
    return [
        {**row, "participant": f"{k}:{row.get('participant')}"} for k, i in enumerate(chosen) for row in people[int(i)]
    ]


def paired_power(n: int, d_z: float, alpha: float) -> float:
    """The power of the two-sided paired t-test with ``n`` participants when the true effect is
    ``d_z`` (the mean difference over its standard deviation, the differences normal): the
    noncentral t with n - 1 degrees of freedom and noncentrality d_z sqrt(n)."""
    from scipy import stats as t

    df, crit, ncp = n - 1, float(t.t.ppf(1 - alpha / 2, n - 1)), abs(d_z) * math.sqrt(n)
    # scipy's noncentral t is unreliable far in its tails (nan for a large noncentrality): there
    # the far tail is taken as nothing and the near one from 1 - cdf, else from the normal.
    upper = float(t.nct.sf(crit, df, ncp))
    if not math.isfinite(upper):
        upper = 1.0 - float(t.nct.cdf(crit, df, ncp))
    if not math.isfinite(upper):
        upper = float(t.norm.sf(crit - ncp))
    lower = float(t.nct.cdf(-crit, df, ncp))
    return min(1.0, max(0.0, upper + (lower if math.isfinite(lower) else 0.0)))


def d_z_interval(d_z: float, n: int, level: float = 0.95) -> tuple[float, float]:
    """The exact confidence interval of d_z from ``n`` pairs: the effects whose noncentral t puts
    the observed t at the interval's two tails (inverting the noncentral t)."""
    from scipy import optimize
    from scipy import stats as t

    df, observed = n - 1, d_z * math.sqrt(n)

    def ncp_at(tail: float) -> float:
        def f(ncp: float) -> float:
            return float(t.nct.cdf(observed, df, ncp)) - tail

        lo, hi, width = observed - 1.0, observed + 1.0, 1.0
        while f(lo) < 0:  # the cdf falls as the noncentrality grows
            width *= 2
            lo = observed - width
        while f(hi) > 0:
            width *= 2
            hi = observed + width
        return float(optimize.brentq(f, lo, hi, xtol=1e-9))

    return ncp_at((1 + level) / 2) / math.sqrt(n), ncp_at((1 - level) / 2) / math.sqrt(n)


def pool_model(
    comparison: Comparison, people: list[list[dict[str, Any]]], participants: tuple[int, ...], alpha: float
) -> dict[str, Any]:
    """The power of the paired test at each N from a model fitted to the pool, with the pool's
    own uncertainty carried through: each participant's difference of means normal with the
    pool's d_z, whose exact 95 % interval gives the power's interval (the power rises with |d_z|;
    an interval of d_z that holds 0 puts the power's lower end at alpha). The bootstrap's Wilson
    interval says only how many replicates were drawn, not how well the pool knows the truth."""
    pairs = stats.participant_means(
        [r for r in _drawn(people, np.arange(len(people))) if r.get("task") == comparison.task],
        comparison.metric,
        comparison.a,
        comparison.b,
    )
    test = stats.paired_ttest(pairs)
    if test.get("d") is None:
        return {"not_computable": f"the pool's paired test: {test.get('not_computable')}"}
    d, n = float(test["d"]), len(pairs)
    lo, hi = d_z_interval(d, n)
    near, far = (0.0 if lo <= 0.0 <= hi else min(abs(lo), abs(hi))), max(abs(lo), abs(hi))
    return {
        "what": "the paired test's power from a normal model of the pool's participants' differences, the pool's "
        "uncertainty about d_z carried through (its exact 95 % interval)",
        "pairs": n,
        "d_z": d,
        "d_z_ci95": [lo, hi],
        "by_participants": [
            {
                "participants": N,
                "power": paired_power(N, d, alpha),
                "power_ci95": [paired_power(N, near, alpha), paired_power(N, far, alpha)],
            }
            for N in participants
        ],
    }


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float | None, float | None]:
    """The 95 % Wilson score interval of a proportion."""
    if n == 0:
        return None, None
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


def summarise(n: int, results: list[dict[str, Any]], alpha: float) -> dict[str, Any]:
    """One N's replicates: power with its interval, effect sizes, median p."""
    done = [r for r in results if r.get("p") is not None]
    found = sum(1 for r in done if r["p"] < alpha)
    d = np.array([r["d"] for r in done if r.get("d") is not None and math.isfinite(r["d"])])
    lo, hi = wilson(found, len(done))
    return {
        "participants": n,
        "replicates": len(results),
        "computable": len(done),
        "not_computable": len(results) - len(done),
        "found": found,
        "power": found / len(done) if done else None,
        "power_ci95": [lo, hi],
        "effect_size_d": {
            "mean": float(d.mean()),
            "median": float(np.median(d)),
            "p05": float(np.percentile(d, 5)),
            "p95": float(np.percentile(d, 95)),
        }
        if d.size
        else None,
        "median_p": float(np.median([r["p"] for r in done])) if done else None,
        "trials_per_side_median": [
            float(np.median([r["n_a"] for r in results])),
            float(np.median([r["n_b"] for r in results])),
        ]
        if results
        else None,
    }


def power(
    comparison: str | Comparison,
    participants: tuple[int, ...] = (8, 12, 16, 24, 32),
    replicates: int = 20,
    *,
    seed: int = 1,
    workers: int = 2,
    pool: str | Path | None = None,
    pool_participants: int | None = None,
    fresh: bool = False,
    alpha: float = 0.05,
    out: str | Path | None = None,
    reference: str | Path | None = None,
    trials: int | None = None,
    max_attempts: int | None = None,
    test: str = "paired",
    null: bool = False,
) -> dict[str, Any]:
    """The power of the comparison at each number of participants (see the module docstring)."""
    import tempfile

    from experiments.virtual_study import MAX_ATTEMPTS, run_virtual_study

    c = comparison if isinstance(comparison, Comparison) else parse_comparison(comparison)
    if not participants or any(n < 2 for n in participants):
        raise ComanipError("--participants: each number must be at least 2")
    if replicates < 1:
        raise ComanipError("--replicates must be at least 1")
    if not 0.0 < alpha < 1.0:
        raise ComanipError("--alpha must be between 0 and 1")
    if fresh and pool is not None:
        raise ComanipError("--fresh runs a study per replicate; --pool gives one to draw from: not both")
    if test not in TESTS:
        raise ComanipError(f"--test must be one of {', '.join(TESTS)}, got {test!r}")
    if null and c.b in REFERENCES:
        raise ComanipError("--null swaps a participant's two conditions: it needs two conditions, not a reference")
    against_reference = c.b in REFERENCES
    null_rng = np.random.default_rng([seed, 7919])
    root = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="comanip-power-"))
    root.mkdir(parents=True, exist_ok=True)
    refs = study_analysis.references(reference)
    attempts = max_attempts or MAX_ATTEMPTS
    by_n: dict[int, list[dict[str, Any]]] = {}
    source: dict[str, Any]
    if fresh:
        studies = 0
        for n in participants:
            for r in range(replicates):
                replicate_seed = int(np.random.SeedSequence([seed, n, r]).generate_state(1)[0] % (2**31))
                run_virtual_study(
                    n, replicate_seed, workers, out=root / f"fresh-n{n}-r{r}", trials=trials, max_attempts=attempts
                )
                drawn = read_pool(root / f"fresh-n{n}-r{r}")
                if null:
                    drawn = swapped_at_random(drawn, c.a, c.b, null_rng)
                rows = [row for p in drawn for row in p]
                by_n.setdefault(n, []).append(apply_test(c, rows, refs, test))
                studies += 1
        source = {"kind": "fresh", "virtual_studies": studies}
    else:
        if pool is None:
            size = pool_participants or max(participants)
            pool = root / "pool"
            run_virtual_study(size, seed, workers, out=pool, trials=trials, max_attempts=attempts)
        people = read_pool(pool)
        rng = np.random.default_rng(seed)
        for n in participants:
            for _ in range(replicates):
                chosen = rng.integers(0, len(people), n)
                drawn = [people[int(i)] for i in chosen]
                if null:
                    drawn = swapped_at_random(drawn, c.a, c.b, null_rng)
                by_n.setdefault(n, []).append(apply_test(c, _drawn(drawn, np.arange(len(drawn))), refs, test))
        source = {"kind": "pool", "pool": str(pool), "pool_participants": len(people), "drawn": "with replacement"}
    table = [summarise(n, by_n[n], alpha) for n in participants]
    warnings = []
    model: dict[str, Any]
    if source["kind"] != "pool":
        model = {"not_computable": "fresh replicates share no pool: their interval is the replicates' own"}
    elif null:
        model = {"not_computable": "with --null there is no difference by construction: its interval is Wilson's"}
    elif against_reference or test != "paired":
        model = {"not_computable": "the pool's uncertainty is carried through for the paired test only"}
    else:
        model = pool_model(c, people, participants, alpha)
        for row in model.get("by_participants", []):
            lo, hi = row["power_ci95"]
            if hi - lo > 0.5:
                warnings.append(
                    f"a pool of {model['pairs']} cannot tell the power at N = {row['participants']}: anywhere from "
                    f"{lo:.2f} to {hi:.2f} (pool_model); a larger pool narrows it"
                )
                break
    if source["kind"] == "pool" and max(participants) > len(people) / 2:
        warnings.append(
            f"N up to {max(participants)} drawn from a pool of {len(people)}: replicates share most of their "
            "participants and the pool's own chance difference, so the power (and, with --null, the false-positive "
            "rate) is overstated; use a pool several times the largest N, or --fresh"
        )
    used = (
        "the paper's unpaired two-sided t-test against the reference's summary"
        if against_reference
        else "the within-subject paired two-sided t-test on participants' means"
        if test == "paired"
        else "the paper's unpaired two-sided t-test over the analysed trials (the study analysis's)"
    )
    result = {
        "comparison": str(c),
        "test": used,
        "null": null,
        "warnings": warnings,
        "alpha": alpha,
        "seed": seed,
        "source": source,
        "by_participants": table,
        "pool_model": model,
        "out": str(root),
    }
    result["plot"] = _plot(result, root / "power.png")
    result["report"] = _page(result, root / "power.html")
    (root / "power.json").write_text(json.dumps(result, indent=1))
    return result


def _plot(result: dict[str, Any], path: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in result["by_participants"] if r["power"] is not None]
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    ns = [r["participants"] for r in rows]
    power = [r["power"] for r in rows]
    lows = [max(0.0, r["power"] - r["power_ci95"][0]) for r in rows]
    highs = [max(0.0, r["power_ci95"][1] - r["power"]) for r in rows]
    left.errorbar(ns, power, yerr=[lows, highs], marker="o", capsize=4)
    left.axhline(0.8, color="#888", linestyle="--", linewidth=1, label="0.8")
    left.set_ylim(-0.02, 1.02)
    left.set_xlabel("participants")
    left.set_ylabel(f"power (p < {result['alpha']})")
    left.set_title(result["comparison"])
    left.legend()
    left.grid(alpha=0.3)
    with_d = [r for r in rows if r["effect_size_d"]]
    median = [r["effect_size_d"]["median"] for r in with_d]
    spread = [
        [m - r["effect_size_d"]["p05"] for m, r in zip(median, with_d, strict=True)],
        [r["effect_size_d"]["p95"] - m for m, r in zip(median, with_d, strict=True)],
    ]
    right.errorbar([r["participants"] for r in with_d], median, yerr=spread, marker="s", capsize=4, color="#b05")
    right.axhline(0.0, color="#888", linewidth=1)
    right.set_xlabel("participants")
    right.set_ylabel("Cohen's d (median, 5-95 %)")
    right.set_title("effect size")
    right.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _page(result: dict[str, Any], path: Path) -> str:
    from html import escape

    def cell(v: Any, digits: int = 2) -> str:
        return "-" if v is None else f"{v:.{digits}f}" if isinstance(v, float) else escape(str(v))

    model = {m["participants"]: m for m in result["pool_model"].get("by_participants", [])}
    rows = "".join(
        f"<tr><td>{r['participants']}</td><td>{r['replicates']}</td><td>{r['not_computable']}</td><td>{cell(r['power'])}</td>"
        f"<td>{cell(r['power_ci95'][0])}-{cell(r['power_ci95'][1])}</td>"
        f"<td>{cell((r['effect_size_d'] or {}).get('median'))}</td><td>{cell(r['median_p'], 4)}</td>"
        + (
            f"<td>{cell(m['power'])} ({cell(m['power_ci95'][0])}-{cell(m['power_ci95'][1])})</td>"
            if (m := model.get(r["participants"]))
            else "<td>-</td>"
        )
        + "</tr>"
        for r in result["by_participants"]
    )
    warned = "".join(f"<p><b>Warning:</b> {escape(w)}</p>" for w in result["warnings"])
    src = result["source"]
    how = (
        f"a pool of {src['pool_participants']} simulated participants, drawn with replacement"
        if src["kind"] == "pool"
        else f"{src['virtual_studies']} fresh virtual studies"
    )
    html = (
        "<!doctype html><html><head><meta charset='utf-8'><title>Power</title>"
        "<style>body{font-family:sans-serif;max-width:60em;margin:2em "
        "auto}table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:.3em "
        ".6em;text-align:right}</style></head><body>"
        f"<h1>Power: {escape(result['comparison'])}</h1><p>{escape(result['test'])}, alpha {result['alpha']}; "
        f"replicates from {escape(how)}. "
        "A model output: what a study would find if participants behaved like the simulated people.</p>"
        "<table><tr><th>participants</th><th>replicates</th><th>not computable</th><th>power</th><th>95 % "
        "interval</th><th>median d</th><th>median p</th><th>pool model: power (95 % interval)</th></tr>"
        f"{rows}</table>{warned}<p><img src='power.png' alt='power and effect size against participants' "
        "width='100%'></p></body></html>"
    )
    path.write_text(html)
    return str(path)
