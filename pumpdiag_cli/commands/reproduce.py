"""`pumpdiag reproduce`: every experiment of the paper and REPORT.md."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from pumpdiag_cli.commands.common import Log, quiet, start, trained_models
from pumpdiag_cli.commands.compare import report_section as compare_section
from pumpdiag_cli.commands.diagnose import alarm_section, diagnose_scenarios, write_diagnosis
from pumpdiag_cli.commands.severity import report_section
from pumpdiag_cli.commands.sweep_alpha import parse_alphas, run_sweep
from pumpdiag_cli.commands.two_fault import diagnose_pairs
from pumpdiag_cli.commands.unknown import diagnose_unknown
from pumpdiag_cli.config import Config
from pumpdiag_cli.io import figurefiles, manifests, runfolder
from pumpdiag_cli.report import tables
from pumpdiag_cli.report.report_md import (
    NO,
    YES,
    Cell,
    Check,
    build_report,
    checks_table,
    definitions,
    earlier,
    held_steps,
    single_fault_checks,
    tally,
    verdict,
)


def fault_signatures(config: Config) -> dict[str, np.ndarray]:
    """Relative change of each measured channel at each catalogued fault's full size."""
    from pumpdiag_cli.pump.faults import combined_theta
    from pumpdiag_cli.pump.model import measure, nominal_measurement, operating_state

    y0 = nominal_measurement(config.pump)
    x0 = operating_state(config.pump)
    return {f: measure(x0, combined_theta(config, (f,)), config.pump) / y0 - 1.0 for f in config.faults}


def _reading_single(config: Config, t3: pd.DataFrame, checks: list[Check]) -> str:
    """The honest reading of Table 3, written from the numbers."""
    from pumpdiag_cli.report.paper import TABLE3
    from pumpdiag_cli.units import CHANNELS

    mm = t3[t3["method"] == "MM"].set_index("scenario")
    lo, hi = mm["eps_d_median"].min(), mm["eps_d_median"].max()
    paper = [c for c in checks if c.paper]
    count = tally(paper)
    lines = [f"Of the paper's {len(paper)} single-fault claims in the checks table, {count['holds']} hold for every "
             f"fault, {count['mixed']} for some faults only, {count['tie']} are ties everywhere and "
             f"{count['does not hold']} fail everywhere; a tie (equal medians) is not counted as support. The plain "
             f"MM detects well into the ramp (median ε_d {lo:.2f}–{hi:.2f}; the paper's single runs 0.43–0.79)."]
    s4_never = any(c.claim.startswith("MM holds S3 wrongly during S4") and verdict(c) == "**does not hold**"
                   for c in checks)
    signatures = fault_signatures(config)
    late = [s for s in mm.index if not math.isnan(mm.loc[s, "eps_i_median"]) and mm.loc[s, "eps_i_median"] > 1.0]
    for fault in late:
        sig = signatures[fault]
        cos = {g: float(sig @ v / (np.linalg.norm(sig) * np.linalg.norm(v))) for g, v in signatures.items() if g != fault}
        twin = max(cos, key=cos.get)
        moved = lambda v: ", ".join(f"{CHANNELS[c]} {100 * v[c]:+.1f} %" for c in range(len(v)) if abs(v[c]) > 1e-9)  # noqa: E731
        ratio = np.linalg.norm(signatures[twin]) / np.linalg.norm(sig)
        lines.append(
            f"The MM isolates {fault} only after its ramp has ended (median ε_i {mm.loc[fault, 'eps_i_median']:.2f}). "
            f"This is the geometry, not the filter: at full size {fault} moves the measurements by ({moved(sig)}) "
            f"and {twin} by ({moved(signatures[twin])}), almost the same direction (cosine {cos[twin]:.4f}), so "
            f"{fault}'s ramp passes through {twin}'s signature at about {100 * ratio:.0f} % of its course and the "
            f"bank holds {twin} there (the wrong-isolation column) — the kind of confusion the paper reports "
            "between S4 and S3" + (", which does not occur here (S4 is never held as S3: see the checks table)."
                                   if s4_never else "."))
    wrong = t3[(t3["method"] == "MM") & (t3["wrong_isolation_steps_mean"] > 1)]
    if len(wrong):
        fused = t3[t3["method"] == "SVM-MM"]
        shorter = [r.scenario for r in wrong.itertuples()
                   if (fused[fused["scenario"] == r.scenario]["wrong_isolation_steps_mean"] < r.wrong_isolation_steps_mean).all()]
        lines.append("Wrong isolations by the MM (mean steps after onset with another fault above the threshold): "
                     + ", ".join(f"{r.scenario} {r.wrong_isolation_steps_mean:.0f}" for r in wrong.itertuples())
                     + (f"; SVM-MM at every α_p shortens them for {', '.join(shorter)}." if shorter else "."))
    fa = t3[t3["method"] == "SVM-MM"]
    if len(fa):
        lines.append("The price of the SVM's help is false alarms before onset: up to "
                     f"{fa['false_alarm_steps_mean'].max():.1f} steps on average for SVM-MM against "
                     f"{t3[t3['method'] == 'MM']['false_alarm_steps_mean'].max():.1f} for the MM; the paper's "
                     "\"more fluctuation near the threshold at 0.95\" shows up as these.")
    svm = _svm_reading(t3)
    if svm:
        lines.append(svm)
    d = config.diagnosis
    cap = 1.0 - (1 + len(config.faults) - 1) * d.floor
    a = min(d.alpha_p)
    need = (d.threshold - a * cap) / (1.0 - a) if a < 1 else float("nan")
    earlier = [f for f in mm.index if (f, 1.0) in TABLE3 and mm.loc[f, "eps_d_median"] < TABLE3[f, 1.0][0]]
    ours = t3[(t3["method"] == "SVM-MM") & (abs(t3["alpha_p"] - a) < 1e-12)]["eps_d_median"]
    lines.append(
        "Our numbers are medians over noise seeds, the paper's single runs on a geometry and tuning it does not "
        "print, so the comparison is of shape, not digits. Our MM detects earlier than the paper's for "
        f"{', '.join(earlier) if earlier else 'no fault'}. Our SVM-MM({a:g}) detects at median ε_d "
        f"{ours.min():.2f}–{ours.max():.2f}, not at the paper's ≈ 0.01: with the floor the MM's S0 probability is at "
        f"most {cap:.2f}, so the fused one falls below {d.threshold:g} only once the SVM's S0 probability drops under "
        f"{need:.2f}, and our SVM stays confident of the normal state early in the ramp.")
    return "\n\n".join(lines)


def _svm_reading(t3: pd.DataFrame) -> str:
    """The SVM-only row (α_p = 0; not in the paper's tables), read against the MM and SVM-MM."""
    svm = t3[t3["method"] == "SVM"].set_index("scenario")
    mm = t3[t3["method"] == "MM"].set_index("scenario")
    fused = t3[t3["method"] == "SVM-MM"]
    if svm.empty or mm.empty or fused.empty:
        return ""
    faults = [f for f in svm.index if f in mm.index]
    iso = [f for f in faults if earlier_than(svm.loc[f, "eps_i_median"], mm.loc[f, "eps_i_median"])]
    worse = [f for f in faults if svm.loc[f, "wrong_isolation_steps_mean"] > mm.loc[f, "wrong_isolation_steps_mean"] + 1e-12]
    others = t3[t3["method"] != "SVM"]
    first = all(svm.loc[f, "eps_d_median"] <= others[others["scenario"] == f]["eps_d_median"].min() + 1e-12
                for f in faults)
    text = (f"The SVM alone (α_p = 0; the paper does not tabulate it) detects {'earliest of all methods' if first else 'at'} "
            f"(median ε_d {svm['eps_d_median'].min():.2f}–{svm['eps_d_median'].max():.2f}) and isolates earlier than the MM for "
            f"{', '.join(iso) if iso else 'no fault'}, but it judges each step on its own: "
            f"{svm['false_alarm_steps_mean'].min():.1f}–{svm['false_alarm_steps_mean'].max():.1f} false-alarm steps "
            f"before onset against {fused['false_alarm_steps_mean'].max():.1f} at most for SVM-MM")
    if worse:
        text += (", and more wrong-isolation steps than the MM for "
                 + ", ".join(f"{f} ({svm.loc[f, 'wrong_isolation_steps_mean']:.0f} vs "
                             f"{mm.loc[f, 'wrong_isolation_steps_mean']:.0f})" for f in worse))
    return (text + ". Fused at α_p close to 1, the MM's recursion smooths this step-to-step noise while keeping part "
            "of the SVM's lead — the paper's case for SVM-MM.")


def earlier_than(a: float, b: float) -> bool:
    """Strictly earlier, where "never" (NaN) is later than any step."""
    return earlier(a, b).outcome == YES


def s4_held_as_s3(config: Config, diagnoses: list) -> Cell | None:
    """SPEC §9's "MM holds S3 wrongly during S4", measured: steps after S4's onset at which
    the plain MM holds S3 above the threshold (mean over seeds, seeds with any, peak p_S3)."""
    for scenario, d in diagnoses:
        if scenario.name == "S4" and "S3" in d.states:
            onset = scenario.onsets[0]
            steps = held_steps(d.p_mm, d.states, "S3", onset, config.diagnosis.threshold)
            peak = float(np.median(d.p_mm[:, onset:, d.states.index("S3")].max(axis=1)))
            return Cell(f"{steps.mean():.1f} steps, {int((steps > 0).sum())}/{len(steps)} seeds "
                        f"(median peak p_S3 {peak:.2f})", YES if steps.mean() > 0 else NO)
    return None


def pair_checks(t4: pd.DataFrame) -> tuple[list[Check], list[str]]:
    """Table 4's claim: SVM-MM detects and isolates both faults earlier than the MM once the
    model set is updated; cases are pair: fault."""
    cases = [f"{s}: {f}" for s, f in dict.fromkeys(zip(t4["scenario"], t4["fault"]))]
    alphas = sorted({float(a) for a in t4.loc[t4["method"] == "SVM-MM", "alpha_p"]}, reverse=True)
    checks = []
    for col, what in (("eps_d_median", "detects"), ("eps_i_median", "isolates")):
        for a in alphas:
            cells = {}
            for (scenario, fault), part in t4.groupby(["scenario", "fault"], sort=False):
                mm = part[part["method"] == "MM"]
                fu = part[(part["method"] == "SVM-MM") & (abs(part["alpha_p"] - a) < 1e-12)]
                if len(mm) and len(fu):
                    cells[f"{scenario}: {fault}"] = earlier(float(fu[col].iloc[0]), float(mm[col].iloc[0]))
            checks.append(Check(f"two faults: SVM-MM({a:g}) {what} earlier than MM (median {'ε_d' if col == 'eps_d_median' else 'ε_i'})",
                                cells))
    return checks, cases


def bottom_line(t3: pd.DataFrame, checks: list[Check], config: Config) -> str:
    """Three lines: detection, isolation, and how the paper's claims fare."""
    mm = t3[t3["method"] == "MM"].set_index("scenario")
    fused = t3[t3["method"] == "SVM-MM"]
    faults = list(mm.index)
    alphas = sorted({float(a) for a in fused["alpha_p"]})
    det = [f for f in faults if all(earlier_than(r, mm.loc[f, "eps_d_median"])
                                    for r in fused[fused["scenario"] == f]["eps_d_median"])]
    iso = [f for f in faults if all(earlier_than(r, mm.loc[f, "eps_i_median"])
                                    for r in fused[fused["scenario"] == f]["eps_i_median"])]
    gain_i = [mm.loc[f, "eps_i_median"] - fused[fused["scenario"] == f]["eps_i_median"].min() for f in iso]
    label = " and ".join(f"SVM-MM({a:g})" for a in sorted(alphas, reverse=True))
    paper = [c for c in checks if c.paper]
    count = tally(paper)
    weak = [c.claim for c in paper if verdict(c) != "**holds**"]
    line1 = (f"**Detection:** {label} detect {'every fault' if det == faults else (', '.join(det) or 'no fault')} "
             f"earlier than the plain MM (median ε_d {fused['eps_d_median'].min():.2f}–{fused['eps_d_median'].max():.2f} "
             f"against {mm['eps_d_median'].min():.2f}–{mm['eps_d_median'].max():.2f}), at a cost of up to "
             f"{fused['false_alarm_steps_mean'].max():.1f} false-alarm steps per run before onset "
             f"(MM {mm['false_alarm_steps_mean'].max():.1f}).")
    line2 = (f"**Isolation:** both isolate {'every fault' if iso == faults else (', '.join(iso) or 'no fault')} "
             "earlier than the MM" + (f", but by little (at most {max(gain_i):.3f} in ε_i)" if gain_i else "")
             + (f"; the MM isolates {', '.join(f for f in faults if mm.loc[f, 'eps_i_median'] > 1)} only after the "
                "ramp (ε_i > 1)" if (mm["eps_i_median"] > 1).any() else "") + ".")
    line3 = (f"**The paper's claims (SPEC §9, Table 4):** {count['holds']} of {len(paper)} hold in every case"
             + (f"; not confirmed here: {'; '.join(weak)}" if weak else "")
             + f". Medians over {config.monte_carlo.seeds} noise seeds against the paper's single runs: "
             "compare shapes, not digits.")
    return "\n".join(f"- {line}" for line in (line1, line2, line3))


def provenance() -> str:
    """pumpdiag's version, the git commit of its source tree (or "unknown"), and the date."""
    import datetime as dt
    import subprocess

    from pumpdiag_cli.version import __version__

    root = Path(__file__).resolve().parents[2]
    commit = "unknown"
    try:
        top = subprocess.run(["git", "-C", str(root), "rev-parse", "--show-toplevel"], capture_output=True,
                             text=True, timeout=10)
        if top.returncode == 0 and Path(top.stdout.strip()).resolve() == root:
            head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True,
                                  text=True, timeout=10)
            dirty = subprocess.run(["git", "-C", str(root), "diff", "--quiet", "HEAD", "--", "pumpdiag_cli", "configs"],
                                   capture_output=True, timeout=10)
            if head.returncode == 0:
                commit = head.stdout.strip() + (" (with uncommitted changes)" if dirty.returncode == 1 else "")
    except (OSError, subprocess.SubprocessError):
        pass
    date = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return f"pumpdiag {__version__}, commit {commit}, generated {date}."


def run_reproduce(*, config: Config, out: Path, log: Log = quiet, echo: Log = quiet, figures: bool = True) -> Path:
    """Train, diagnose the paper's scenarios, sweep α_p and write REPORT.md: Table 3 and
    Figure 5, Table 4 and Figures 7–8, the unknown-fault result and the α_p trade-off.

    REPORT.md is ``sections``, a list of (title, Markdown) in order; to add one, append
    it (one call) before the report is built. ``checks`` rows go into the checks table
    at the top, and the bottom line counts them. ``echo`` gets the bottom line (stdout).
    Without ``figures`` (or with no figure format on), no figure is drawn and REPORT.md
    shows none.
    """
    figures = figures and bool(figurefiles.current_formats())
    started = start(out, config)
    models, evaluations = trained_models(config, out, log)
    model_path = out / "svm.skops"
    seeds = config.monte_carlo.seeds
    diagnoses: list = []
    probs, mets, counts = diagnose_scenarios(config, models, config.scenarios.single, seeds, out, log,
                                             diagnoses=diagnoses, figures=figures)
    t3 = write_diagnosis(config, out, probs, mets)
    checks = single_fault_checks(t3, config.scenarios.single, config.diagnosis.alpha_p,
                                 s4_held_as_s3(config, diagnoses))
    del probs
    t3_md = (out / "table3.md").read_text(encoding="utf-8").split("\n", 2)[2]
    figures5 = "\n".join(f"![Figure 5, {s}](figure5_{s}.png)" for s in config.scenarios.single)
    claims = [checks_table(checks, config.scenarios.single)]
    pair_rows: list[Check] = []
    sections = [
        ("Table 3: single faults, ours beside the paper's", t3_md),
        ("Reading of Table 3", _reading_single(config, t3, checks)),
        ("Figure 5: probabilities over steps (seed 0" + ("; PDFs beside the PNGs)" if "pdf" in
                                                          figurefiles.current_formats() else ")"), figures5),
    ]
    if config.scenarios.pairs:
        t4, t4_md = diagnose_pairs(config, models, seeds, out, log, figures=figures)
        pair_rows, cases = pair_checks(t4)
        claims.append("Two faults in sequence (Table 4), after each method's own model-set update:\n\n"
                      + checks_table(pair_rows, cases))
        figures78 = "\n".join(f"![Figure {7 + i}, {a}+{b}](figure{7 + i}_{a}+{b}.png)"
                              for i, (a, b) in enumerate(config.scenarios.pairs))
        sections += [("Table 4: two faults in sequence, ours beside the paper's", t4_md),
                     ("Figures 7–8: two faults, model-set switch marked (seed 0)", figures78)]
    if config.scenarios.unknown:
        unknown, unknown_md = diagnose_unknown(config, models, seeds, out, log, figures=figures)
        shown = "\n".join(f"![Unknown fault {n}](figure_unknown_{n}.png)" for n in config.scenarios.unknown)
        sections += [("Faults outside the catalogue", unknown_md + "\n" + _reading_unknown(config, unknown) + "\n\n" + shown)]
    sections.append(alarm_section(config, models, log, diagnoses))
    summary = run_sweep(config=config, out=out, alphas=parse_alphas(None, config), seeds=config.sweep.seeds,
                        faults=config.scenarios.single, model=model_path, log=log, manifest=False, figures=figures)
    sections += [("α_p sweep", _reading_sweep(summary, config.sweep.seeds)
                  + "\n\n![ε against α_p](sweep_eps.png)\n![trade-off](sweep_tradeoff.png)\n\n"
                  + "Full table: [sweep_summary.md](sweep_summary.md).")]
    sections.append(report_section(config, models, out, log, diagnoses))
    sections.append(("Which method wins", compare_section(config, out, model_path, log)))
    from pumpdiag_cli.commands.sweep import mismatch_section  # the plant helper's section (issue 8)

    sections.append(("When the pump differs from the model", mismatch_section(config, out / "mismatch", log=log)))
    sections.append(("SVM", f"Held-out accuracy {evaluations['S0'].accuracy:.3f}, Brier {evaluations['S0'].brier:.3f} "
                     "for the single-fault set; all sets in [svm_report.md](svm_report.md)."))
    sections[:0] = [("How to read ε", definitions(config)),
                    ("The paper's claims, checked (SPEC §9)",
                     "Each cell compares medians over seeds: \"<\" earlier (or more), \"=\" a tie, which is not "
                     "counted as support. \"verdict\" holds only where every case is strictly better.\n\n"
                     + "\n".join(claims))]
    bottom = bottom_line(t3, checks + pair_rows, config)
    preface = provenance() + "\n\n**Bottom line**\n\n" + bottom
    report = build_report(config, sections, preface)
    if not figures:   # no figure files: no images in the report
        report = "\n".join(line for line in report.split("\n") if not line.startswith("!["))
    runfolder.write_text(out / "REPORT.md", report)
    manifests.write_manifest(out, config, started, {"seeds": list(range(seeds)), "sweep_seeds": config.sweep.seeds,
                                             "cholesky_jitter": counts["jitter"]})
    log(f"wrote {out / 'REPORT.md'}")
    for line in bottom.splitlines():         # the bottom line is the result to show
        echo(line.removeprefix("- ").replace("**", ""))
    return out


def _reading_unknown(config: Config, unknown: pd.DataFrame) -> str:
    after = config.schedule.ramp_steps + config.schedule.fault_steps
    parts = []
    for scenario, part in unknown.groupby("scenario", sort=False):
        mm = part[part["method"] == "MM"].iloc[0]
        best = part.loc[part["unknown_steps_mean"].idxmax()]
        parts.append(
            f"{scenario}: the MM reports \"unknown\" on {mm.unknown_steps_mean:.0f} of {after} steps after onset and "
            f"holds a wrong catalogued fault on {mm.wrong_isolation_steps_mean:.0f}; the most \"unknown\" method is "
            f"{tables.method_label(best.method, best.alpha_p)} ({best.unknown_steps_mean:.0f} steps).")
    floor = config.diagnosis.floor
    m = 1 + len(config.faults)
    cap = 1 - (m - 1) * floor
    no_floor = unknown[unknown["method"] == "MM, no floor"]
    with_floor = unknown[unknown["method"] == "MM"]
    compare = ""
    if len(no_floor) and len(with_floor):
        compare = (f" Without the floor the MM reports \"unknown\" on {no_floor['unknown_steps_mean'].mean():.0f} "
                   f"steps on average (against {with_floor['unknown_steps_mean'].mean():.0f} with it): once a model "
                   "wins, the others' probabilities fall to numbers so small that they cannot recover, so the winner is "
                   "held whatever comes next.")
    return ("The paper's conclusion claims that when no model fits, no probability passes the threshold and the "
            "method reports an unknown state. " + " ".join(parts) + f" With {m} states the floor ({floor:g}) caps "
            f"the winner at {cap:.2f}, above the {config.diagnosis.threshold:g} threshold, so the floor alone never "
            "forces \"unknown\"; what it does is keep every model alive so the probabilities can move."
            + compare + " \"Unknown\" therefore shows only while two or more models explain the data about "
            "equally well. Eq. 5 compares models only with each other, so a change that one wrong model explains "
            "best is reported as that fault, however badly it fits: the claim holds for changes that fall between "
            "catalogued faults, not for changes that resemble one of them.")


def _reading_sweep(summary: pd.DataFrame, seeds: int) -> str:
    """One table: per fault, the plain MM against the smallest α_p of the grid, and the
    largest α_p whose median ε_d is within 0.01 of the best."""
    rows, knees = [], []
    for scenario, part in summary.groupby("scenario", sort=False):
        part = part.sort_values("alpha_p")
        mm, lo = part.iloc[-1], part.iloc[0]
        best = part["eps_d_median"].min()
        knee = part[part["eps_d_median"] <= best + 0.01]["alpha_p"].max()
        knees.append((scenario, knee <= part["alpha_p"].min() + 1e-12))
        rows.append([scenario, f"{mm.eps_d_median:.3f} → {lo.eps_d_median:.3f}",
                     f"{mm.false_alarm_steps_mean:.2f} → {lo.false_alarm_steps_mean:.2f}",
                     f"{mm.eps_i_median:.3f} → {lo.eps_i_median:.3f}", f"{knee:g}"])
    lo_a, hi_a = summary["alpha_p"].min(), summary["alpha_p"].max()
    text = (f"{seeds} seeds per fault, α_p from {lo_a:g} to {hi_a:g}; each cell goes from α_p = {hi_a:g} (the MM) to "
            f"α_p = {lo_a:g}.\n\n"
            + tables.markdown_table(["fault", "median ε_d", "false-alarm steps", "median ε_i",
                                     "largest α_p within 0.01 of the best ε_d"], rows) + "\n")
    plateau = [s for s, at_end in knees if not at_end]
    still = [s for s, at_end in knees if at_end]
    if plateau:
        text += (f"Below that α_p, for {', '.join(plateau)}, detection no longer speeds up while the false alarms "
                 "before onset keep growing as α_p falls")
        text += f"; {', '.join(still)} still gains down to the grid's end." if still else "."
    else:
        text += "Every fault still gains down to the grid's end."
    return text
