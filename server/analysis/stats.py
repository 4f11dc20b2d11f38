"""The paper's statistics: mean and std per condition (Table avg_std), unpaired t-tests with
Cohen's d and Sawilowsky's labels (Table stat_sig_quant), Pearson correlation matrices per task
(Tables trans and rot), Wilcoxon rank-sum tests, and survey means and t-tests per statement.

All tests are two-sided. The t-test is Student's unpaired test (``scipy.stats.ttest_ind`` with
``equal_var=True``), the paper's "unpaired t-test"; Cohen's d uses the pooled standard deviation
(``ddof=1``). A comparison with fewer than 2 values on a side is reported as not computable.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

# Sawilowsky (2009), "New effect size rules of thumb": the label of |d| is the largest whose
# lower bound it reaches.
SAWILOWSKY = ((2.0, "huge"), (1.2, "very large"), (0.8, "large"), (0.5, "medium"), (0.2, "small"), (0.01, "very small"))


def _scipy_stats() -> Any:
    """scipy.stats, imported when a test first runs (~1.4 s: not at the server's start)."""
    from scipy import stats

    return stats


def sawilowsky(d: float) -> str:
    size = abs(d)
    for bound, label in SAWILOWSKY:
        if size >= bound:
            return label
    return "negligible"


def finite(values: Iterable[Any]) -> list[float]:
    return [float(v) for v in values if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)]


def describe(values: Iterable[Any]) -> dict[str, Any]:
    x = finite(values)
    n = len(x)
    return {"n": n, "mean": float(np.mean(x)) if n else None, "std": float(np.std(x, ddof=1)) if n > 1 else None}


def cohens_d(a: Sequence[float], b: Sequence[float]) -> float:
    na, nb = len(a), len(b)
    pooled = math.sqrt(((na - 1) * np.var(a, ddof=1) + (nb - 1) * np.var(b, ddof=1)) / (na + nb - 2))
    return float((np.mean(a) - np.mean(b)) / pooled) if pooled > 0 else math.inf if np.mean(a) != np.mean(b) else 0.0


def ttest(a: Iterable[Any], b: Iterable[Any]) -> dict[str, Any]:
    """Unpaired two-sided t-test of ``a`` against ``b`` with Cohen's d and its label."""
    x, y = finite(a), finite(b)
    if len(x) < 2 or len(y) < 2:
        return {
            "n_a": len(x),
            "n_b": len(y),
            "t": None,
            "p": None,
            "d": None,
            "effect": None,
            "not_computable": "fewer than 2 values on a side",
        }
    result = _scipy_stats().ttest_ind(x, y, equal_var=True, alternative="two-sided")
    d = cohens_d(x, y)
    return {
        "n_a": len(x),
        "n_b": len(y),
        "t": float(result.statistic),
        "p": float(result.pvalue),
        "d": d,
        "effect": sawilowsky(d),
    }


def ttest_from_stats(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    """The same test from means, stds and counts (a reference group known only by its summary)."""
    if not a.get("n") or not b.get("n") or a["n"] < 2 or b["n"] < 2 or a.get("std") is None or b.get("std") is None:
        return {
            "n_a": a.get("n", 0),
            "n_b": b.get("n", 0),
            "t": None,
            "p": None,
            "d": None,
            "effect": None,
            "not_computable": "fewer than 2 values on a side",
        }
    result = _scipy_stats().ttest_ind_from_stats(
        a["mean"], a["std"], a["n"], b["mean"], b["std"], b["n"], equal_var=True, alternative="two-sided"
    )
    pooled = math.sqrt(((a["n"] - 1) * a["std"] ** 2 + (b["n"] - 1) * b["std"] ** 2) / (a["n"] + b["n"] - 2))
    d = (a["mean"] - b["mean"]) / pooled if pooled > 0 else math.inf
    return {
        "n_a": a["n"],
        "n_b": b["n"],
        "t": float(result.statistic),
        "p": float(result.pvalue),
        "d": float(d),
        "effect": sawilowsky(d),
    }


def participant_means(
    rows: Iterable[dict[str, Any]], metric: str, a: str, b: str, *, key: str = "condition"
) -> list[tuple[float, float]]:
    """Each participant's mean of ``metric`` under ``a`` and under ``b`` (``rows``' ``key``), for
    the participants with a finite value under both, in the order they first appear."""
    sums: dict[Any, dict[str, list[float]]] = {}
    for r in rows:
        value, side = r.get(metric), r.get(key)
        if side not in (a, b) or value is None or not math.isfinite(float(value)):
            continue
        sums.setdefault(r.get("participant"), {a: [], b: []})[side].append(float(value))
    return [(float(np.mean(v[a])), float(np.mean(v[b]))) for v in sums.values() if v[a] and v[b]]


def paired_ttest(pairs: Sequence[tuple[float, float]]) -> dict[str, Any]:
    """Two-sided paired t-test on participants' means (``(a, b)`` each): the within-subject test,
    which holds its alpha when participants differ in level or in how they respond to a
    condition (their trials are not independent of one another); Cohen's d_z (the mean
    difference over its standard deviation) and its label."""
    n = len(pairs)
    if n < 2:
        return {"n_pairs": n, "t": None, "p": None, "d": None, "effect": None, "not_computable": "fewer than 2 pairs"}
    diff = np.array([x - y for x, y in pairs])
    sd = float(np.std(diff, ddof=1))
    if sd == 0.0:
        return {
            "n_pairs": n,
            "t": None,
            "p": None,
            "d": None,
            "effect": None,
            "not_computable": "every participant's difference is the same",
        }
    result = _scipy_stats().ttest_1samp(diff, 0.0, alternative="two-sided")
    d = float(diff.mean()) / sd
    return {"n_pairs": n, "t": float(result.statistic), "p": float(result.pvalue), "d": d, "effect": sawilowsky(d)}


def ranksum(a: Iterable[Any], b: Iterable[Any]) -> dict[str, Any]:
    """Wilcoxon rank-sum test (two-sided)."""
    x, y = finite(a), finite(b)
    if not x or not y:
        return {"n_a": len(x), "n_b": len(y), "statistic": None, "p": None, "not_computable": "no values on a side"}
    result = _scipy_stats().ranksums(x, y, alternative="two-sided")
    return {"n_a": len(x), "n_b": len(y), "statistic": float(result.statistic), "p": float(result.pvalue)}


def correlation_matrix(rows: Sequence[dict[str, Any]], metrics: Sequence[str]) -> dict[str, Any]:
    """Pearson's r (and p) between every pair of metrics, over the rows where both are finite."""
    out: dict[str, Any] = {"metrics": list(metrics), "r": {}, "p": {}, "n": {}}
    for i, a in enumerate(metrics):
        for b in metrics[i + 1 :]:
            pairs = [(r[a], r[b]) for r in rows if finite([r.get(a)]) and finite([r.get(b)])]
            key = f"{a}|{b}"
            out["n"][key] = len(pairs)
            x = np.array([p[0] for p in pairs], dtype=float)
            y = np.array([p[1] for p in pairs], dtype=float)
            if len(pairs) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
                out["r"][key] = out["p"][key] = None
                continue
            result = _scipy_stats().pearsonr(x, y, alternative="two-sided")
            out["r"][key], out["p"][key] = float(result.statistic), float(result.pvalue)
    return out


def by(rows: Iterable[dict[str, Any]], *keys: str) -> dict[tuple[Any, ...], list[dict[str, Any]]]:
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault(tuple(row.get(k) for k in keys), []).append(row)
    return dict(sorted(groups.items(), key=lambda kv: tuple(str(v) for v in kv[0])))


def avg_std_table(
    rows: Sequence[dict[str, Any]], metrics: Sequence[str], keys: Sequence[str] = ("condition", "task")
) -> list[dict[str, Any]]:
    """Mean and std of every metric per condition (the form of Table avg_std)."""
    return [
        {**dict(zip(keys, group, strict=True)), **{m: describe(r.get(m) for r in members) for m in metrics}}
        for group, members in by(rows, *keys).items()
    ]


def survey_statistics(rows: Sequence[dict[str, Any]], labels: Sequence[str]) -> list[dict[str, Any]]:
    """Per statement: mean and std per label and the unpaired t-test between the first two labels.

    ``rows``: one per answer, with ``item``, ``label`` and ``answer`` (the survey export)."""
    out = []
    for (item,), members in by(rows, "item").items():
        entry: dict[str, Any] = {"item": item}
        for label in labels:
            entry[label] = describe(r["answer"] for r in members if r.get("label") == label)
        if len(labels) >= 2:
            a = [r["answer"] for r in members if r.get("label") == labels[0]]
            b = [r["answer"] for r in members if r.get("label") == labels[1]]
            entry["ttest"] = ttest(a, b)
        out.append(entry)
    return out
