"""Regenerate ``examples/pump_bar.csv``, the sample recording of the README.

It is pumpdiag's own simulation of fault S3 (piston sticking, one plunger lost over the
ramp), noise seed 0 of the built-in paper config, written the way a data logger might:
pressures in bar, flow in m³/s, a ``time`` column in seconds (an illustrative 0.1 s
sampling period; the paper gives none) and a few empty cells where a sensor dropped out.
It carries no truth columns, like a real recording.

    python examples/make_pump_bar.py            # rewrites examples/pump_bar.csv
"""

from __future__ import annotations

import sys
from pathlib import Path

from pumpdiag_cli.config import Config
from pumpdiag_cli.experiments.simulate import scenario_by_name, simulate
from pumpdiag_cli.units import CHANNELS, UNIT_FACTORS

FAULT = "S3"
PERIOD_S = 0.1
#: The file's unit for each channel (the README's --units example).
UNITS = {"N": "r/min", "M": "N·m", "p_i": "bar", "p_o": "bar", "q": "m3/s"}
#: (step, channel) cells left empty: sensor drop-outs.
MISSING = ((57, "p_i"), (142, "q"), (143, "q"), (250, "p_o"), (311, "M"))


def recording() -> str:
    config = Config()
    y = simulate(config, scenario_by_name(config, FAULT), [0])[0]        # (steps, 5), internal units
    lines = ["time," + ",".join(CHANNELS)]
    for k, row in enumerate(y):
        cells = []
        for c, channel in enumerate(CHANNELS):
            value = row[c] / UNIT_FACTORS[channel][UNITS[channel]]       # internal unit → the file's unit
            cells.append("" if (k, channel) in MISSING else f"{value:.7g}")
        lines.append(f"{k * PERIOD_S:.1f}," + ",".join(cells))
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).with_name("pump_bar.csv")
    target.write_text(recording(), encoding="utf-8")
    print(target)
