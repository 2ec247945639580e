"""`pumpdiag monitor` (issue 26): one pump's sample-to-event time through stdin, a fleet's time
per pump-sample against `diagnose` on the same data as one file, publish-to-event on the MQTT
loopback, and peak memory against the stream's length and the number of pumps.

    python benchmarks/bench_monitor.py                 # 1,000 pumps × 200 steps, 2,000 paced samples
    python benchmarks/bench_monitor.py --quick         # 100 pumps, 300 paced samples
    python benchmarks/bench_monitor.py --skip-mqtt     # without the broker (needs mosquitto and paho-mqtt)
    python benchmarks/bench_monitor.py --fleet-severity both   # the fleet with and without severity/RUL
    python benchmarks/bench_monitor.py --prognosis     # the cost of prognosis.models / from_detection only

Severity and RUL are on (``prognosis.write``, the default) in every figure unless it says
otherwise: the monitor streams them and ``diagnose`` writes severity.csv, so the fleet's ratio
is like for like. The floor of the end-to-end figure is measured too: a Python echo (a line
read from the pipe, a line written and flushed) paced the same way, and the in-process time
of one sample through ``monitor.stream.advance`` with severity on and off, alternating.

Targets (2-core machine): ≤ 200 µs per sample for one pump, ≤ 3 × diagnose's time per
pump-sample for the fleet, ≤ 50 ms publish-to-event, memory flat in the length and linear in
the pumps. Every figure is printed with the load average it was measured under.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
CLI = [sys.executable, "-m", "pumpdiag_cli"]
CHANNELS = ("N", "M", "p_i", "p_o", "q")


def load() -> str:
    return "load average " + ", ".join(f"{v:.2f}" for v in os.getloadavg())


def recording(config, pumps: int, steps: int, path: Path) -> Path:
    """``pumps`` runs of fault S2 (seeds 0…), ``steps`` steps each (the fault's ramp over the
    middle half), interleaved by step."""
    from pumpdiag_cli.config import load_config
    from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate

    quarter = max(steps // 4, 1)
    config = load_config(None, [f"schedule.normal_steps={quarter}", f"schedule.ramp_steps={2 * quarter}",
                                f"schedule.fault_steps={steps - 3 * quarter}"])
    y = simulate(config, scenario_by_name(config, "S2"), range(pumps))[:, :steps]
    step = np.tile(np.arange(steps), pumps)
    frame = pd.DataFrame({"run": np.repeat([f"p{i}" for i in range(pumps)], steps), "time": step,
                          **{c: y[..., j].reshape(-1) for j, c in enumerate(CHANNELS)}})
    frame = frame.iloc[np.lexsort((np.repeat(np.arange(pumps), steps), step))]
    frame.to_csv(path, index=False, float_format="%.10g")
    return path


def timed(cmd: list[str], stdin: Path | None = None) -> tuple[float, int]:
    """Wall time and peak RSS (bytes, from /proc while it runs) of a command."""
    t = time.perf_counter()
    with open(stdin, "rb") if stdin else open(os.devnull, "rb") as fh:
        proc = subprocess.Popen(cmd, stdin=fh, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=ENV)
        peak = 0
        while proc.poll() is None:
            try:
                for line in Path(f"/proc/{proc.pid}/status").read_text().splitlines():
                    if line.startswith("VmHWM:"):
                        peak = max(peak, int(line.split()[1]) * 1024)
            except OSError:
                pass
            time.sleep(0.02)
        err = proc.stderr.read().decode()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {err}")
    return time.perf_counter() - t, peak


#: The floor of the paced figure: a sample line read from the pipe and an event line written
#: and flushed, nothing else (the same pipes, the same Python).
ECHO = ("import sys\nsys.stdin.readline()\nfor line in sys.stdin:\n    sys.stdout.write('{\"event\": \"status\", \"step\": ' + "
        "line.split(',', 2)[1] + '}\\n')\n    sys.stdout.flush()\n")


def paced_latency(model: Path, sets: list[str], one: Path, samples: int, echo: bool = False) -> np.ndarray:
    """One pump through stdin, one sample at a time: write a line, read its event
    (monitor.report_every = 1 gives one status event per sample, and a severity event while a
    fault is reported); seconds per sample. ``echo``: the floor, :data:`ECHO` instead."""
    lines = one.read_text().splitlines()
    cmd = [sys.executable, "-c", ECHO] if echo else [*CLI, "monitor", *sets, "--set", "monitor.report_every=1",
                                                       "--model", str(model), "--source", "-"]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, bufsize=1, env=ENV)
    # the unit check holds a pump's first 30 samples back: send 40, take their events
    proc.stdin.write("\n".join(lines[:41]) + "\n")
    proc.stdin.flush()
    while json.loads(proc.stdout.readline()).get("step") != 39:
        pass
    out = []
    for line in lines[41:samples + 41]:
        t = time.perf_counter()
        proc.stdin.write(line + "\n")
        proc.stdin.flush()
        while json.loads(proc.stdout.readline())["event"] != "status":
            pass
        out.append(time.perf_counter() - t)
    proc.stdin.close()
    proc.wait(timeout=60)
    return np.array(out)


def in_process(model: Path, sets: list[str], pumps: int, steps: int, every: int,
               variants: dict[str, list[str]] | None = None) -> dict[str, np.ndarray]:
    """``monitor.stream.advance`` of one sample per pump at a time, severity on and off
    alternating sample by sample (the same records, ``monitor.report_every`` = ``every``):
    seconds per pump-sample, from step 40. ``variants``: other configs (name → --set
    values) alternated the same way instead of severity on/off."""
    from pumpdiag_cli.commands.common import load_or_train, quiet
    from pumpdiag_cli.commands.monitor import _warm_up
    from pumpdiag_cli.config import load_config
    from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate
    from pumpdiag_cli.monitor.parse import Record
    from pumpdiag_cli.monitor.stream import Core, Fleet, advance

    plain = [s for s in sets if s != "--set"]
    runs = {}
    variants = variants or {w: [f"prognosis.write={w}"] for w in ("true", "false")}
    for name, extra in variants.items():
        config = load_config(None, [*plain, *extra, f"monitor.report_every={every}"])
        with tempfile.TemporaryDirectory() as tmp:
            svm = load_or_train(config, model, Path(tmp), quiet)["S0"]
        core = Core(config, svm)
        _warm_up(core)
        runs[name] = (core, Fleet.empty(core))
    quarter = steps // 4
    sim = load_config(None, [f"schedule.normal_steps={quarter}", f"schedule.ramp_steps={2 * quarter}",
                             f"schedule.fault_steps={steps - 3 * quarter}"])
    y = simulate(sim, scenario_by_name(sim, "S2"), range(pumps))[:, :steps]
    times: dict[str, list[float]] = {w: [] for w in runs}
    for k in range(steps):
        records = [Record(f"p{g}", float(k), k, y[g, k].copy()) for g in range(pumps)]
        for write, (core, fleet) in runs.items():
            t = time.perf_counter()
            advance(core, fleet, records)
            if k >= 40:
                times[write].append((time.perf_counter() - t) / pumps)
    return {w: np.array(v) for w, v in times.items()}


#: The prognosis variants of ``--prognosis``, alternated sample by sample.
PROGNOSIS = {"linear IMM": [],
             "3 models": ["prognosis.models=[linear,exponential,random_walk]"],
             "candidates": ["prognosis.from_detection=true"],
             "3 models + candidates": ["prognosis.models=[linear,exponential,random_walk]",
                                       "prognosis.from_detection=true"]}


def prognosis_costs(model: Path, sets: list[str], pumps: int) -> None:
    """Per pump-sample in process, each variant of :data:`PROGNOSIS` alternating (report_every 10)."""
    for n, steps in ((1, 400), (pumps, 100)):
        inp = in_process(model, sets, n, steps, 10, PROGNOSIS)
        print(f"in process, monitor.stream.advance, {n} pump(s), one sample each at a time, report_every 10 "
              f"({load()}): " + "; ".join(f"{k} {np.median(v) * 1e6:.1f} µs" for k, v in inp.items())
              + " per pump-sample (median, alternating)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mqtt_latency(model: Path, sets: list[str], one: Path, samples: int, rate: float) -> np.ndarray | None:
    exe = shutil.which("mosquitto") or ("/usr/sbin/mosquitto" if Path("/usr/sbin/mosquitto").exists() else None)
    try:
        import paho.mqtt.client as mqtt
    except ImportError:
        mqtt = None
    if exe is None or mqtt is None:
        print("MQTT: skipped (needs mosquitto and paho-mqtt)")
        return None
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        conf = Path(tmp) / "m.conf"
        conf.write_text(f"listener {port} 127.0.0.1\nallow_anonymous true\n")
        broker = subprocess.Popen([exe, "-c", str(conf)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(0.5)
        proc = subprocess.Popen([*CLI, "monitor", *sets, "--set", "monitor.report_every=1", "--model", str(model),
                                 "--source", f"mqtt://127.0.0.1:{port}", "--client-id", f"bench-{port}"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
        received: dict[int, float] = {}

        def read():
            for line in proc.stdout:
                e = json.loads(line)
                if e["event"] == "status":
                    received[e["step"]] = time.perf_counter()

        reader = threading.Thread(target=read, daemon=True)
        reader.start()
        buffer = ""
        while "mqtt: subscribed" not in buffer:
            buffer += proc.stderr.readline()
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
        client.connect("127.0.0.1", port)
        client.loop_start()
        frame = pd.read_csv(one)
        sent = {}
        for i, row in enumerate(frame.head(samples).itertuples(index=False)):
            payload = json.dumps({"time": row.time, **{c: getattr(row, c) for c in CHANNELS}})
            sent[i] = time.perf_counter()
            client.publish("pumpdiag/p0/samples", payload, qos=1)
            time.sleep(1.0 / rate)
        time.sleep(1.0)
        client.loop_stop()
        proc.terminate()
        proc.wait(timeout=30)
        broker.terminate()
        broker.wait(timeout=10)
    return np.array([received[k] - sent[k] for k in sorted(received) if k in sent and k >= 40])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pumps", type=int, default=1000)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--paced", type=int, default=2000)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--skip-mqtt", action="store_true")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each fleet command (the fastest counts)")
    ap.add_argument("--fleet-severity", choices=("on", "off", "both"), default="on",
                    help="the fleet with severity/RUL on (the default: monitor streams them, diagnose writes "
                         "severity.csv), off (prognosis.write=false on both), or both")
    ap.add_argument("--prognosis", action="store_true",
                    help="only the in-process cost per pump-sample of prognosis.models and prognosis.from_detection "
                         "(1 pump and --pumps pumps, alternating with the linear IMM alone)")
    args = ap.parse_args()
    if args.quick:
        args.pumps, args.paced = 100, 300
    from pumpdiag_cli.config import load_config

    sets = ["--set", "schedule.normal_steps=1000", "--set", "schedule.ramp_steps=2000", "--set",
            "schedule.fault_steps=1000", "--set", "monitor.stale_after=0"]
    config = load_config(None, [s for s in sets if s != "--set"])
    with tempfile.TemporaryDirectory(prefix="bench-monitor-") as tmp:
        tmp = Path(tmp)
        subprocess.run([*CLI, "train-svm", *sets, "-o", str(tmp / "svm"), "-q"], check=True, env=ENV,
                       stdout=subprocess.DEVNULL)
        model = tmp / "svm" / "svm.skops"
        print(f"# pumpdiag monitor benchmark ({os.cpu_count()} cores); severity/RUL on (prognosis.write, the "
              "default) unless a line says otherwise")

        if args.prognosis:
            prognosis_costs(model, sets, args.pumps)
            return
        one = recording(config, 1, 4000, tmp / "one.csv")
        lat = paced_latency(model, sets, one, args.paced)
        floor = paced_latency(model, sets, one, args.paced, echo=True)
        print(f"one pump, paced through stdin, severity on ({len(lat)} samples, half with a fault reported, "
              f"{load()}): sample → event median {np.median(lat) * 1e6:.0f} µs, p95 "
              f"{np.percentile(lat, 95) * 1e6:.0f} µs (target ≤ 200 µs)")
        print(f"  floor: a Python echo over the same pipes, paced the same way ({load()}): median "
              f"{np.median(floor) * 1e6:.0f} µs, p95 {np.percentile(floor, 95) * 1e6:.0f} µs")
        for pumps, every in ((1, 1), (200, 10)):
            inp = in_process(model, sets, pumps, 400 if pumps == 1 else 140, every)
            print(f"  in process, monitor.stream.advance, {pumps} pump(s), one sample each at a time, "
                  f"report_every {every} "
                  f"({load()}): severity on median {np.median(inp['true']) * 1e6:.1f} µs, off "
                  f"{np.median(inp['false']) * 1e6:.1f} µs per pump-sample (alternating)")

        base = [*CLI, "monitor", *sets, "--model", str(model), "--source"]
        runs = {}
        for n in (4000, 40000):   # two lengths: the difference is the time per sample, start-up cancelled
            long = recording(config, 1, n, tmp / f"long{n}.csv")
            runs[n] = timed([*base, "-"], long)
        (t1, r1), (t2, r2) = runs[4000], runs[40000]
        print(f"one pump piped at once ({load()}): {(t2 - t1) / 36000 * 1e6:.1f} µs per sample (wall {t1:.2f} s at "
              f"4,000 samples, {t2:.2f} s at 40,000); peak RSS {r1 / 2**20:.0f} MiB and {r2 / 2**20:.0f} MiB "
              f"(ratio {r2 / r1:.2f}: 1.00 is flat in the length)")

        n_small = max(args.pumps // 10, 1)
        fleet = recording(config, args.pumps, args.steps, tmp / "fleet.csv")
        small = recording(config, n_small, args.steps, tmp / "fleet_small.csv")
        for severity in (("on", "off") if args.fleet_severity == "both" else (args.fleet_severity,)):
            write = ["--set", f"prognosis.write={'true' if severity == 'on' else 'false'}"]
            diag = [*CLI, "diagnose", *sets, *write, "--model", str(model), "--no-figures",
                    "--probabilities", "none", "-q", "--force", "--measurements"]
            mon = [*CLI, "monitor", *sets, *write, "--model", str(model), "--source"]
            # the fastest of --repeat runs of each, alternating: the machine is shared
            d_small, d, m_small, m = ((1e9, 0),) * 4
            for _ in range(args.repeat):
                d_small = min(d_small, timed([*diag, str(small), "-o", str(tmp / "d0")]))
                d = min(d, timed([*diag, str(fleet), "-o", str(tmp / "d1")]))
                m_small = min(m_small, timed([*mon, str(small)]))
                m = min(m, timed([*mon, str(fleet)]))
            (d_small, _), (d, d_rss), (m_small, m_rss_small), (m, m_rss) = d_small, d, m_small, m
            samples = (args.pumps - n_small) * args.steps
            per_m, per_d = (m - m_small) / samples, (d - d_small) / samples
            what = ("severity on: monitor streams severity/RUL events, diagnose writes severity.csv"
                    if severity == "on" else "severity off: prognosis.write=false on both")
            print(f"fleet of {args.pumps} pumps × {args.steps} steps interleaved, {what} ({load()}): monitor "
                  f"{per_m * 1e6:.2f} µs per pump-sample (wall {m:.2f} s), diagnose on the same file "
                  f"{per_d * 1e6:.2f} µs (wall {d:.2f} s); ratio {per_m / per_d:.2f} (target ≤ 3; the "
                  f"{n_small}-pump runs' times taken off; the fastest of {args.repeat} runs each); "
                  f"wall ratio {m / d:.2f}")
            print(f"peak RSS ({severity}): monitor {m_rss / 2**20:.0f} MiB at {args.pumps} pumps, "
                  f"{m_rss_small / 2**20:.0f} MiB at {n_small}; diagnose {d_rss / 2**20:.0f} MiB at {args.pumps}")
        if not args.skip_mqtt:
            lat = mqtt_latency(model, sets, one, args.paced, rate=100.0)
            if lat is not None and len(lat):
                print(f"MQTT loopback, 100 samples/s ({len(lat)} samples, {load()}): publish → event median "
                      f"{np.median(lat) * 1e3:.1f} ms, p95 {np.percentile(lat, 95) * 1e3:.1f} ms (target ≤ 50 ms)")


if __name__ == "__main__":
    main()
