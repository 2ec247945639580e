"""`pumpdiag replay`: a recording played back as a live stream, at a chosen speed, to stdout
(for ``pumpdiag monitor --source -``) or into an MQTT broker (the ``mqtt`` extra)."""

from __future__ import annotations

import csv
import json
import time
from collections.abc import Callable
from pathlib import Path

from pumpdiag_cli.commands.common import Log, quiet
from pumpdiag_cli.errors import InputError
from pumpdiag_cli.monitor.parse import DEFAULT_PUMP, PUMP_KEYS


def _paced(rows, rate: float):
    """``rows`` at ``rate`` per second (0: as fast as they come), without drift."""
    start = time.monotonic()
    for i, row in enumerate(rows):
        if rate > 0:
            wait = start + i / rate - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        yield row


def run_replay(*, file: Path, rate: float = 50.0, target: str = "-", topic: str = "pumpdiag/{pump}/samples",
               emit: Callable[[str], None] = print, log: Log = quiet) -> int:
    """Play ``file`` (a CSV measurement file) line by line at ``rate`` rows per second:
    to ``emit`` (``target`` ``-``: the header, then each row as written) or to the broker
    ``mqtt://host:port`` (each row a JSON message on ``topic`` with ``{pump}`` its pump,
    QoS 1). Returns the rows sent."""
    file = Path(file)
    if not file.is_file():
        raise InputError(f"replay: recording not found: {file}")
    if rate < 0:
        raise InputError(f"--rate {rate:g}: must be 0 (as fast as possible) or more")
    with open(file, encoding="utf-8", newline="") as fh:
        header = fh.readline().rstrip("\r\n")
        if target == "-":
            emit(header)
            n = 0
            for line in _paced((line.rstrip("\r\n") for line in fh), rate):
                emit(line)
                n += 1
            log(f"replayed {n} rows of {file}")
            return n
        return _publish(file, fh, header, rate, target, topic, log)


def _publish(file, fh, header, rate, target, topic, log) -> int:
    try:
        import paho.mqtt.client as mqtt
    except ImportError:
        raise InputError("replay into mqtt://… needs paho-mqtt: pip install 'pumpdiag[mqtt]'") from None
    from pumpdiag_cli.monitor.sources import _broker

    host, port = _broker(target)
    names = next(csv.reader([header]))
    key = next((k for k in PUMP_KEYS if k in names), None)
    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id="")
    try:
        client.connect(host, port, keepalive=30)
    except OSError as exc:
        raise InputError(f"replay: cannot reach the broker {host}:{port}: {exc}") from None
    client.loop_start()
    n = 0
    sent = []
    try:
        for row in _paced(csv.reader(fh), rate):
            if not row:
                continue
            record = dict(zip(names, row))
            pump = record.get(key, DEFAULT_PUMP) if key else DEFAULT_PUMP
            sent.append(client.publish(topic.format(pump=pump), json.dumps(record), qos=1))
            n += 1
        for info in sent:
            info.wait_for_publish(timeout=30)
    finally:
        client.loop_stop()
        client.disconnect()
    log(f"published {n} rows of {file} to {host}:{port}")
    return n
