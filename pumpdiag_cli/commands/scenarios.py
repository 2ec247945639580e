"""The configured scenarios simulated and diagnosed over seeds, and their probability figures
(Figure 5 and its kin): what ``diagnose`` without a file, ``unknown`` and ``reproduce`` run."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log, ramp_spans
from pumpdiag_cli.commands.run_tables import (
    fault_names,
)
from pumpdiag_cli.config import Config
from pumpdiag_cli.diagnosis import verdict
from pumpdiag_cli.experiments.pipeline import Diagnosis, diagnose, shown_methods, single_model_set
from pumpdiag_cli.experiments.simulate import Scenario, scenario_by_name, simulate
from pumpdiag_cli.io import figurefiles, runfolder
from pumpdiag_cli.report import tables

#: At most this many probability figures for a measurement file (one per run).
MAX_RUN_FIGURES = 20

FIGURE_TITLES = {"figure5": "Figure 5", "figure_unknown": "Unknown fault", "figure_run": "Measured run"}


def percentile_words(values: np.ndarray, index: int) -> str:
    """Where run ``index``'s value sits among all (NaN = never), as words for a title."""
    v = values[index]
    if np.isnan(v):
        return f"never ({int(np.isnan(values).sum())} of {len(values)} never)"
    reached = values[~np.isnan(values)]
    return f"{v:.2f} ({100 * np.mean(reached <= v):.0f}th percentile)"


def _seed_place(config: Config, scenario: Scenario, d: Diagnosis, index: int) -> tuple[str, list[dict]]:
    """The title words placing run ``index`` among the seeds (MM's ε_d, ε_i), and each
    panel's detection and isolation steps."""
    labels, p = tables.method_axis(d)
    fault = scenario.faults[0]
    true = d.states.index(fault) if fault in d.states else -1
    n = len(p)
    m = verdict.truth_metrics(p, None, np.full(n, true), np.full(n, scenario.onsets[0]),
                              np.full(n, scenario.ramp_steps), config.diagnosis.threshold)
    marks = [{"detection": step_or_none(m["detection_step"][index, j]), "isolation": step_or_none(m["isolation_step"][index, j])}
             for j in range(len(labels))]
    place = f"MM ε_d {percentile_words(m['eps_d'][:, 0], index)}"
    if true > 0:
        place += f", ε_i {percentile_words(m['eps_i'][:, 0], index)}"
    return place, marks


def step_or_none(value: float) -> int | None:
    return None if np.isnan(value) else int(value)


def panels(d: Diagnosis, index: int) -> list[tuple[str, np.ndarray]]:
    if d.shown is not None:   # the methods chosen with --method
        return [(tables.method_label(m, a), p[index]) for m, a, p in shown_methods(d)]
    panels = [("MM", d.p_mm[index]), ("SVM", d.p_svm[index])]
    return panels + [(f"SVM-MM (α_p = {a:g})", d.p_fused[index, i]) for i, a in enumerate(d.alphas)]


def figure5(config: Config, scenario: Scenario, diagnosis: Diagnosis, seed: int, index: int, out: Path,
             kind: str = "figure5") -> None:
    """Figure 5's panels (MM, SVM, each SVM-MM) for seed ``index`` of a simulated batch, with
    each method's detection and isolation marked and the seed's place among the seeds."""
    place, marks = _seed_place(config, scenario, diagnosis, index)
    spans = ramp_spans(scenario) if scenario.faults != ("S0",) else []
    title = f"{FIGURE_TITLES[kind]} ({scenario.name}), seed {seed} of {len(diagnosis.p_mm)}: {place}"
    shown = panels(diagnosis, index)
    from pumpdiag_cli.report import plots  # matplotlib: imported by a run that draws, not by one without figures

    # built and drawn in a forked process where it can (figurefiles.draw_figures), not here
    figurefiles.draw_figures(out, [(lambda: plots.probability_figure(shown, diagnosis.states, config.diagnosis.threshold,
                                                                     title, spans, names=fault_names(config),
                                                                     marks=marks),
                                    runfolder.safe_child(out, f"{kind}_{scenario.name}").name)], children=1)


def diagnose_scenarios(config: Config, models: dict[str, Any], names: Sequence[str], seeds: int,
                       out: Path, log: Log, kind: str = "figure5", diagnoses: list | None = None,
                       figures: bool = True, probabilities: bool = True,
                       ) -> tuple[list[pd.DataFrame], list[pd.DataFrame], dict[str, int]]:
    """Simulate and diagnose each single-fault (or unknown-fault) scenario; ``diagnoses``,
    if given, collects (scenario, Diagnosis) pairs for further use."""
    model_set = single_model_set(config)
    probs, mets, counts = [], [], {"jitter": 0, "missing_steps": 0}
    with figurefiles.batched():   # the scenarios' figures drawn by one process, started after the last
        for name in names:
            scenario = scenario_by_name(config, name)
            y = simulate(config, scenario, range(seeds))
            log(f"diagnosing {name}: {seeds} seeds × {scenario.steps} steps")
            d = diagnose(config, y, model_set, models[model_set.key], config.diagnosis.alpha_p)
            if probabilities:
                probs.append(tables.probabilities_frame(name, range(seeds), d, config.diagnosis.threshold))
            mets.append(tables.metrics_frame(scenario, range(seeds), d, config.diagnosis.threshold))
            counts["jitter"] += d.jitter
            if figures:
                figure5(config, scenario, d, 0, 0, out, kind)
            if diagnoses is not None:
                diagnoses.append((scenario, d))
    return probs, mets, counts


#: At most this many probability figures for a measurement file (one per run).
