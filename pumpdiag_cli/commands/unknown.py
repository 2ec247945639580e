"""Faults outside the catalogue: how long each method says "unknown"."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log
from pumpdiag_cli.commands.scenarios import diagnose_scenarios
from pumpdiag_cli.config import Config
from pumpdiag_cli.io import runfolder, tablefiles
from pumpdiag_cli.report import tables


def diagnose_unknown(config: Config, models: dict[str, Any], seeds: int, out: Path, log: Log,
                     figures: bool = True) -> tuple[pd.DataFrame, str]:
    """Faults outside the catalogue: how long each method says "unknown", how long it holds a
    wrong catalogued fault."""
    if not config.scenarios.unknown:
        return pd.DataFrame(), "No unknown-fault scenario is configured (scenarios.unknown)."
    from pumpdiag_cli.diagnosis.probability import mm_recursion

    runs: list = []
    _, mets, _ = diagnose_scenarios(config, models, list(config.scenarios.unknown), seeds, out, log,
                                    kind="figure_unknown", diagnoses=runs, figures=figures)
    for scenario, d in runs:
        # The floor's role: the same filters' likelihoods through the plain MM without it.
        p_no_floor = mm_recursion(d.loglik, 0.0).p_fused[:, 0]
        plain = d._replace(alphas=np.zeros(0), p_mm=p_no_floor, p_fused=d.p_fused[:, :0])
        frame = tables.metrics_frame(scenario, range(seeds), plain, config.diagnosis.threshold)
        mets.append(frame[frame["method"] == "MM"].assign(method="MM, no floor"))
    metrics = pd.concat(mets, ignore_index=True)
    tablefiles.write_csv(out / "metrics_unknown.csv", metrics.drop(columns=["eps_i"]))
    after = config.schedule.ramp_steps + config.schedule.fault_steps
    rows, summary = [], []
    for (scenario, method, alpha), part in metrics.groupby(["scenario", "method", "alpha_p"], sort=False):
        change = config.scenarios.unknown[scenario].model_dump()
        desc = ", ".join(f"{k} = {v:+g}" for k, v in change.items() if v)
        rec = {"scenario": scenario, "change": desc, "method": method, "alpha_p": alpha, "seeds": len(part),
               "eps_d_median": float(np.nanmedian(part["eps_d"])) if part["eps_d"].notna().any() else np.nan,
               "unknown_steps_mean": float(part["unknown_steps"].mean()),
               "wrong_isolation_steps_mean": float(part["wrong_isolation_steps"].mean()),
               "steps_after_onset": after}
        summary.append(rec)
        rows.append([scenario, desc, tables.method_label(method, alpha), tables.fmt(rec["eps_d_median"]),
                     f"{rec['unknown_steps_mean']:.1f} / {after}", f"{rec['wrong_isolation_steps_mean']:.1f} / {after}"])
    frame = pd.DataFrame(summary)
    tablefiles.write_csv(out / "unknown.csv", frame)
    md = (f"Means over {seeds} seeds of the {after} steps after onset. \"Unknown\": no state above the threshold "
          "(Eq. 13); \"wrong fault\": a catalogued fault held above it.\n\n"
          + tables.markdown_table(["scenario", "change", "method", "ε_d median", "unknown steps", "wrong-fault steps"], rows))
    runfolder.write_text(out / "unknown.md", "# Faults outside the catalogue\n\n" + md)
    return frame, md
