"""The figures a user waits for (issue 27): which `--figures` draws, in which `--figure-format`,
drawn in forked processes beside the numbers; a file's overview timeline (a row per run) and the
run figure's raw channels with the alarm episodes shaded by fault."""

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from pumpdiag_cli.cli.app import app  # noqa: E402
from pumpdiag_cli.commands.file_figures import chosen_runs, worst_run  # noqa: E402
from pumpdiag_cli.io import figurefiles  # noqa: E402
from pumpdiag_cli.report.run_plots import OVERVIEW_ROWS, overview_figure, run_figure  # noqa: E402
from pumpdiag_cli.units import CHANNELS  # noqa: E402

runner = CliRunner()
SVM = ["--set", "svm.train_steps_per_state=100"]
SHORT = ["--set", "schedule.normal_steps=40", "--set", "schedule.ramp_steps=60", "--set", "schedule.fault_steps=20"]
STATES = ["S0", "S1", "S2", "S3", "S4"]


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A model and a 4-run file: three S2 runs (pumpA–C) and pumpZ, pumpC's data with a truth
    that puts the onset 40 steps late, so the alarms of the real fault's first 40 steps are
    false alarms: pumpZ is the worst run."""
    folder = tmp_path_factory.mktemp("figures")
    assert invoke("train-svm", *SVM, "--out", folder / "svm").exit_code == 0
    assert invoke("simulate", *SHORT, "--fault", "S2", "--seeds", "3", "--out", folder / "sim",
                  "--no-figures").exit_code == 0
    frame = pd.read_csv(folder / "sim" / "measurements.csv")
    frame.insert(0, "run", frame["seed"].map({0: "pumpA", 1: "pumpB", 2: "pumpC"}))
    late = frame[frame["seed"] == 2].assign(run="pumpZ")
    late["ramp"] = late["ramp"].shift(40, fill_value=0.0).to_numpy()
    late["true_state"] = np.where(late["ramp"] > 0, "S2", "S0")
    pd.concat([frame, late]).drop(columns=["scenario", "seed", "step"]).to_csv(folder / "runs.csv", index=False)
    return folder


def diagnose_file(files, out, *extra):
    result = invoke("diagnose", *SVM, "--model", files / "svm" / "svm.skops", "--measurements", files / "runs.csv",
                    "--out", out, "-q", *extra)
    assert result.exit_code == 0, result.output
    return {p.name for p in out.iterdir() if p.suffix in (".png", ".pdf")}


def test_figures_none_and_no_figures_write_no_figure(files, tmp_path):
    assert diagnose_file(files, tmp_path / "none", "--figures", "none") == set()
    assert diagnose_file(files, tmp_path / "no", "--no-figures") == set()


def test_figures_overview_writes_exactly_the_overview(files, tmp_path):
    assert diagnose_file(files, tmp_path / "o", "--figures", "overview") == {"figure_overview.png"}


def test_default_figures_are_the_overview_and_the_first_and_worst_runs_drawn_in_forked_processes(
        files, tmp_path, monkeypatch):
    pids = tmp_path / "pids"
    pids.mkdir()
    real = figurefiles._build_and_save

    def recorded(builder, folder, stem):   # which process drew each figure
        (pids / stem).write_text(str(os.getpid()))
        return real(builder, folder, stem)

    monkeypatch.setattr(figurefiles, "_build_and_save", recorded)
    drawn = diagnose_file(files, tmp_path / "d")
    expected = {"figure_overview", "figure_run_pumpA", "figure_run_pumpZ", "severity_run_pumpA", "severity_run_pumpZ"}
    assert drawn == {f"{stem}.png" for stem in expected}
    # every one of them in a child: the severity filters' thread did not stop the fork
    assert {p.name for p in pids.iterdir()} == expected
    assert all(int(p.read_text()) != os.getpid() for p in pids.iterdir())


def test_severity_figures_start_before_severity_csv_is_written_without_waiting_for_the_run_figures(
        files, tmp_path, monkeypatch):
    from pumpdiag_cli.io import figureservers, tablefiles

    events = []   # in the order this process did them: a figure started (sent to the figure server, or
    # forked), waited for, and the severity rows written
    send, fork = figureservers.FigureServer.send, figurefiles.ForkedJob.__init__
    finish, drain, blocks = figurefiles.FigureWriters._finish, figureservers.FigureServer.wait, tablefiles.write_table_blocks

    def sent(self, figures, paths, what):
        events.append(("start", what))
        return send(self, figures, paths, what)

    def forked(self, job, paths, what, *args, **kwargs):
        events.append(("start", what))
        fork(self, job, paths, what, *args, **kwargs)

    def waited(self, job):
        events.append(("wait", job.what))
        return finish(self, job)

    def drained(self):
        events.append(("wait", "the figure server"))
        return drain(self)

    def written(folder, name, *args, **kwargs):
        result = blocks(folder, name, *args, **kwargs)
        events.append(("written", name))
        return result

    monkeypatch.setattr(figureservers.FigureServer, "send", sent)
    monkeypatch.setattr(figurefiles.ForkedJob, "__init__", forked)
    monkeypatch.setattr(figurefiles.FigureWriters, "_finish", waited)
    monkeypatch.setattr(figureservers.FigureServer, "wait", drained)
    monkeypatch.setattr(tablefiles, "write_table_blocks", written)
    diagnose_file(files, tmp_path / "d")
    severity = [k for k, (kind, what) in enumerate(events) if kind == "start" and "severity_run" in what]
    assert len(severity) == 2, events
    # started beside the severity rows' writing, and before any figure was waited for
    assert max(severity) < events.index(("written", "severity")), events
    assert max(severity) < min(k for k, (kind, _) in enumerate(events) if kind == "wait"), events


@pytest.fixture
def forks(monkeypatch):
    """What each process forked from the run itself (a ForkedJob) was started for."""
    started = []
    fork = figurefiles.ForkedJob.__init__

    def forked(self, job, paths, what, *args, **kwargs):
        started.append(what)
        fork(self, job, paths, what, *args, **kwargs)

    monkeypatch.setattr(figurefiles.ForkedJob, "__init__", forked)
    return started


def test_a_files_figures_are_drawn_by_the_figure_server_and_listed_in_the_manifest(files, tmp_path, forks):
    """The figures of a file go to the process forked at the start (it imported matplotlib
    meanwhile), which forks one process per figure: none is forked from the run itself."""
    import json

    out = tmp_path / "d"
    drawn = diagnose_file(files, out)
    assert len(drawn) == 5 and forks == []
    listed = {f["path"]: f.get("sha256") for f in json.loads((out / "manifest.json").read_text())["files"]}
    import hashlib

    assert {name: hashlib.sha256((out / name).read_bytes()).hexdigest() for name in drawn} == \
        {name: listed[name] for name in drawn}
    assert not (out / "INCOMPLETE").exists() and not list(out.glob(".*.tmp"))


def test_figures_too_large_to_send_are_drawn_by_processes_forked_for_them(files, tmp_path, monkeypatch, forks):
    from pumpdiag_cli.io import figureservers

    monkeypatch.setattr(figureservers, "MAX_BATCH_BYTES", 1)   # every figure's numbers "too large"
    drawn = diagnose_file(files, tmp_path / "d")
    assert len(drawn) == 5
    assert {stem for what in forks for stem in what.split("figure(s) ")[1].split(", ")} == {
        name.removesuffix(".png") for name in drawn}


def test_a_figure_that_fails_in_the_figure_server_fails_the_run_naming_it(files, tmp_path, monkeypatch):
    from pumpdiag_cli.commands import file_figures

    def broken(*args, **kwargs):
        raise RuntimeError("no room for the panels")

    monkeypatch.setattr(file_figures, "_draw_run", broken)
    out = tmp_path / "d"
    result = invoke("diagnose", *SVM, "--model", files / "svm" / "svm.skops", "--measurements", files / "runs.csv",
                    "--out", out, "-q")
    assert result.exit_code != 0
    assert "figure_run_pumpA" in result.output and "no room for the panels" in result.output, result.output
    assert "Traceback" not in result.output
    assert not (out / "figure_run_pumpA.png").exists() and not list(out.glob(".*.tmp"))
    assert (out / "INCOMPLETE").exists() and not (out / "manifest.json").exists()


def test_a_drawing_process_that_dies_is_reported_not_waited_for(files, tmp_path, monkeypatch):
    import signal

    from pumpdiag_cli.commands import file_figures

    def killed(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGKILL)

    monkeypatch.setattr(file_figures, "_draw_run", killed)

    def hung(*_):
        raise TimeoutError("the run waited for a figure that cannot come")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.alarm(120)
    try:
        result = invoke("diagnose", *SVM, "--model", files / "svm" / "svm.skops", "--measurements",
                        files / "runs.csv", "--out", tmp_path / "d", "-q")
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    assert result.exit_code != 0
    assert "figure_run_pumpA" in result.output and "its process ended with code -9" in result.output, result.output


@pytest.mark.parametrize("command", ["diagnose", "simulate"])
def test_a_run_without_figures_never_imports_matplotlib(files, tmp_path, command):
    import subprocess
    import sys

    args = {"diagnose": ["diagnose", *SVM, "--model", str(files / "svm" / "svm.skops"),
                         "--measurements", str(files / "runs.csv")],
            "simulate": ["simulate", *SHORT, "--fault", "S2", "--seeds", "2"]}[command]
    code = ("import sys\nfrom pumpdiag_cli.cli.app import app\n"
            f"try:\n    app({[*args, '--out', str(tmp_path / 'd'), '-q', '--no-figures']!r})\n"
            "except SystemExit as exc:\n    assert not exc.code, exc.code\n"
            "print('matplotlib' in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "False"


def test_figure_format_pdf_gives_pdfs_only_and_both_formats_on_request(files, tmp_path):
    pdf = diagnose_file(files, tmp_path / "pdf", "--figures", "overview", "--figure-format", "pdf")
    assert pdf == {"figure_overview.pdf"}
    assert (tmp_path / "pdf" / "figure_overview.pdf").read_bytes().startswith(b"%PDF")
    both = diagnose_file(files, tmp_path / "both", "--figures", "overview", "--figure-format", "pdf,png")
    assert both == {"figure_overview.png", "figure_overview.pdf"}
    wrong = invoke("diagnose", "--figure-format", "svg", "--out", tmp_path / "never")
    assert wrong.exit_code == 2 and "svg" in wrong.output and not (tmp_path / "never").exists()


def test_worst_run_is_the_most_false_alarms_else_the_latest_isolation_else_the_most_episodes():
    rows = pd.DataFrame({"fault": ["S1", "S2", "S3"], "false_alarm_steps": [0.0, 4.0, 1.0], "eps_i": [0.5, 0.2, 0.9],
                         "episodes": [1, 1, 1], "isolated_step": [50.0, 40.0, 60.0]})
    assert worst_run(rows) == 1
    late = rows.assign(false_alarm_steps=0.0)
    assert worst_run(late) == 2
    assert worst_run(late.assign(eps_i=[0.5, np.nan, 0.9])) == 1        # never isolated counts as latest
    plain = rows.drop(columns=["fault", "false_alarm_steps", "eps_i"]).assign(episodes=[1, 3, 2])
    assert worst_run(plain) == 1
    assert chosen_runs("runs", late) == [0, 2] and chosen_runs("all", late) == [0, 1, 2]
    assert chosen_runs("runs", late.iloc[[0]]) == [0] and chosen_runs("overview", late) == []


def _image(fig):
    (ax,) = fig.axes
    (image,) = ax.get_images()
    return ax, np.asarray(image.get_array())


def test_the_overview_has_a_row_per_run_and_groups_beyond_its_limit():
    held = np.zeros((20, 50), dtype=int)
    held[3, 10:30] = 2          # run r3 holds S2 at steps 10–29
    held[7, 40:] = -1           # r7 "unknown" from step 40
    ids = [f"r{i}" for i in range(20)]
    fig = overview_figure(held, STATES, ids, "t", first_alarm=np.where(np.arange(20) == 3, 10, -1))
    ax, image = _image(fig)
    assert image.shape == (20, 50) and (image == held).all()
    assert [t.get_text() for t in ax.get_yticklabels()] == ids
    plt.close(fig)
    many = np.zeros((1000, 30), dtype=int)
    many[:700, 5:] = 3           # 70 % of the runs hold S3 after step 5; the rows keep that split
    many[::200, :] = 1           # five lone S1 runs, each among S3 runs: their groups show S3
    fig = overview_figure(many, STATES, [f"r{i}" for i in range(1000)], "t")
    ax, image = _image(fig)
    assert image.shape[0] == OVERVIEW_ROWS and image.shape[1] == 30
    assert (image[:, 10] == 3).sum() == pytest.approx(0.7 * OVERVIEW_ROWS, abs=1)
    assert image[0, 10] == 3 and (image[-1] == 0).all()
    plt.close(fig)


def test_the_run_figure_has_a_panel_per_channel_and_a_named_span_per_alarm_episode():
    steps = 60
    y = np.tile(np.arange(1.0, 6.0), (steps, 1)) + np.linspace(0, 1, steps)[:, None]
    p = np.full((steps, 5), 0.01)
    p[:, 0] = 0.96
    episodes = [(5, 9, 1), (20, 29, -1), (40, 59, 3)]
    fig = run_figure([("MM", p), ("SVM", p)], STATES, 0.95, "run x", y, episodes,
                     names={"S1": "shaft displacement", "S3": "piston sticking"})
    channel_axes = [ax for ax in fig.axes if ax.get_ylabel().split("\n")[0] in CHANNELS]
    assert [ax.get_ylabel().split("\n")[0] for ax in channel_axes] == list(CHANNELS)
    assert len(fig.axes) == 2 + len(CHANNELS)
    for c, ax in enumerate(channel_axes):
        (line,) = ax.get_lines()
        np.testing.assert_array_equal(line.get_ydata(), y[:, c])
        spans = [patch for patch in ax.patches if isinstance(patch, matplotlib.patches.Rectangle)]
        assert [s.get_label() for s in spans] == ["alarm: S1 shaft displacement", "alarm: unknown",
                                                  "alarm: S3 piston sticking"]
        # each span covers its episode's steps, its last one included
        assert [(s.get_x(), s.get_x() + s.get_width()) for s in spans] == [(5, 10), (20, 30), (40, 60)]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert {"alarm: S1 shaft displacement", "alarm: unknown", "alarm: S3 piston sticking"} <= set(legend)
    assert [t.get_text() for t in channel_axes[0].texts] == ["S1", "?", "S3"]
    plt.close(fig)
