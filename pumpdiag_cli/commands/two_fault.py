"""Two faults in sequence with the model-set update (SPEC §8): Table 4, Figures 7–8."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log, ramp_spans
from pumpdiag_cli.commands.run_tables import fault_names
from pumpdiag_cli.config import Config
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.experiments.simulate import simulate
from pumpdiag_cli.io import figurefiles, runfolder, tablefiles
from pumpdiag_cli.report import tables


def diagnose_pairs(config: Config, models: dict[str, Any], seeds: int, out: Path, log: Log,
                   figures: bool = True) -> tuple[pd.DataFrame, str]:
    """Two faults in sequence with the model-set update: Table 4 and Figures 7–8 (unless not ``figures``)."""
    from pumpdiag_cli.diagnosis.metrics import two_fault_metrics
    from pumpdiag_cli.experiments.pipeline import diagnose_two_faults
    from pumpdiag_cli.experiments.simulate import two_faults
    from pumpdiag_cli.report.paper import TABLE4

    probs, mets = [], []
    with figurefiles.batched():   # the pairs' figures drawn by one process, started after the last
        for i, (first, second) in enumerate(config.scenarios.pairs):
            scenario = two_faults(config, first, second)
            missing = [key for key in ("S0", first) if key not in models]
            if missing:
                raise InputError(f"the model file has no SVM for model set(s) {', '.join(missing)}; "
                                 "run train-svm with this config (it trains one per first fault)")
            log(f"diagnosing {scenario.name}: {seeds} seeds × {scenario.steps} steps, model set switched at isolation")
            y = simulate(config, scenario, range(seeds))
            d = diagnose_two_faults(config, y, first, models, config.diagnosis.alpha_p)
            m = two_fault_metrics(d.p, d.states, first, second, d.switch, scenario.onsets, scenario.ramp_steps,
                                  config.diagnosis.threshold)
            probs.append(tables.two_fault_probabilities_frame(scenario.name, range(seeds), d, config.diagnosis.threshold))
            mets.append(tables.two_fault_metrics_frame(scenario.name, range(seeds), d, m))
            if not figures:
                continue
            from pumpdiag_cli.report import plots  # (a run without figures does not import matplotlib)

            panels = [(tables.method_label(meth, a) + f", switch after step {d.switch[0, mi]}", d.p[0, mi])
                      for mi, (meth, a) in enumerate(d.labels)]
            marks, place = _marks_and_place(m, scenario, 0)
            title = f"Figure {7 + i} ({scenario.name}): two faults in sequence, seed 0 of {seeds}: {place}"
            switches = [int(s) if s >= 0 else None for s in d.switch[0]]
            figurefiles.draw_figures(out, [(lambda panels=panels, title=title, spans=ramp_spans(scenario), switches=switches,
                                            states=d.states, marks=marks: plots.probability_figure(
                                                panels, states, config.diagnosis.threshold, title, spans,
                                                switches=switches, names=fault_names(config), marks=marks),
                                            f"figure{7 + i}_{scenario.name}")], children=1)
    tablefiles.write_csv(out / "probabilities_two_fault.csv", pd.concat(probs, ignore_index=True))
    metrics = pd.concat(mets, ignore_index=True)
    tablefiles.write_csv(out / "metrics_two_fault.csv", metrics)
    t4 = tables.table4_frame(metrics)
    t4["paper_eps_d"] = [TABLE4.get((s, f, a), (np.nan, np.nan))[0] for s, f, a in zip(t4["scenario"], t4["fault"], t4["alpha_p"])]
    t4["paper_eps_i"] = [TABLE4.get((s, f, a), (np.nan, np.nan))[1] for s, f, a in zip(t4["scenario"], t4["fault"], t4["alpha_p"])]
    tablefiles.write_csv(out / "table4.csv", t4)
    rows = [[r.scenario, f"{r.fault} ({'first' if r.order == 1 else 'second'})", tables.method_label(r.method, r.alpha_p),
             tables.fmt_interval(r.eps_d_median, r.eps_d_lo, r.eps_d_hi, r.eps_d_never, r.seeds),
             tables.fmt_interval(r.eps_i_median, r.eps_i_lo, r.eps_i_hi, r.eps_i_never, r.seeds),
             f"{r.false_alarm_steps_mean:.2f}", f"{r.wrong_isolation_steps_mean:.1f}",
             *(("—", "—") if (r.scenario, r.fault, r.alpha_p) not in TABLE4 else
               (tables.fmt(r.paper_eps_d), tables.fmt(r.paper_eps_i)))] for r in t4.itertuples()]
    md = (f"Medians over {seeds} seeds with the central 90 % interval. The first fault's ε count from step "
          f"{config.schedule.normal_steps}, the second's from the second onset (step "
          f"{config.schedule.normal_steps + config.schedule.ramp_steps + config.schedule.fault_steps}); the model set "
          "switches to {F, F+j} at each method's own isolation of the first fault. False alarms of the second fault: "
          "steps between the switch and the second onset with p_F < threshold.\n\n"
          + tables.markdown_table(["pair", "fault", "method", "ε_d median [90 %]", "ε_i median [90 %]",
                                   "false-alarm steps", "wrong-isolation steps", "paper ε_d", "paper ε_i"], rows))
    runfolder.write_text(out / "table4.md", "# Table 4: two faults in sequence\n\n" + md)
    return t4, md


def _marks_and_place(m: dict[str, np.ndarray], scenario, index: int) -> tuple[list[dict], str]:
    """Each panel's detection and isolation steps of both faults (the first fault's
    isolation is the model-set switch, drawn as such), and where seed ``index``'s MM sits
    among the seeds, as title words."""
    from pumpdiag_cli.commands.scenarios import percentile_words

    (k0, k1), t = scenario.onsets, scenario.ramp_steps

    def step(eps: float, onset: int) -> int | None:
        return None if np.isnan(eps) else int(round(onset + eps * t))

    marks = [{"detection": step(m["eps_d_1"][index, j], k0), "detection 2": step(m["eps_d_2"][index, j], k1),
              "isolation 2": step(m["eps_i_2"][index, j], k1)} for j in range(m["eps_d_1"].shape[1])]
    place = (f"MM ε_i {percentile_words(m['eps_i_1'][:, 0], index)} (first), "
             f"{percentile_words(m['eps_i_2'][:, 0], index)} (second)")
    return marks, place
