"""``comanip bench analysis``: the time to analyse a study of ``trials`` trials.

Synthetic trials (:mod:`server.analysis.synthetic`: minimum-jerk movements with noise, 200 Hz,
7-10 s each, with a wrench) stand in for a recorded study; what is timed is what a study's
analysis does: every trial's metrics, then every table (avg_std, controllers vs humans with
t-tests, correlations). With ``files``, the trials are first written as trial files and the
timing includes reading them back (the real pipeline).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

from server.analysis import study
from server.analysis.metrics import trial_metrics
from server.analysis.series import from_trial_file
from server.analysis.synthetic import study_rows, write_trial_file


def bench_analysis(trials: int = 400, *, files: bool = False, seed: int = 0) -> dict[str, Any]:
    t0 = time.perf_counter()
    made = study_rows(trials, seed)
    generated_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="comanip-bench-analysis-") as tmp:
        paths = []
        if files:
            for info, series in made:
                path = Path(tmp) / f"{info['trial_key']}.arrows"
                write_trial_file(path, series, {"trial_id": info["trial_key"], "direction": "left"})
                paths.append(path)
        t1 = time.perf_counter()
        rows = []
        for i, (info, series) in enumerate(made):
            s = from_trial_file(paths[i]) if files else series
            values = trial_metrics(s)
            rows.append({**info, **{k: values[k] for k in (*study.TABLE_METRICS, *study.EXTRA_METRICS)}})
        metrics_s = time.perf_counter() - t1
        t2 = time.perf_counter()
        found = study.tables(rows, [], study.references())
        tables_s = time.perf_counter() - t2
    total = metrics_s + tables_s
    return {
        "trials": trials,
        "from_files": files,
        "samples_per_trial_mean": sum(int(s.t.size) for _, s in made) / trials,
        "machine": {"cpus": os.cpu_count()},
        "generate_s": generated_s,
        "metrics_s": metrics_s,
        "metrics_ms_per_trial": 1000.0 * metrics_s / trials,
        "tables_s": tables_s,
        "analysis_s": total,
        "target_s": 10.0,
        "within_target": total <= 10.0,
        "significance_rows": len(found["significance"]),
    }
