"""The history of a stream: an embedded SQLite database (stdlib) of every event and,
with ``monitor.history_probabilities``, every sample's probabilities; ``pumps`` holds each
pump's state now (what ``pumpdiag monitor --report`` prints).

Rows are keyed by the record they came from (``events.key`` = seq:event:pump:method; a
record's ``stale`` events name several pumps), and written
with INSERT OR IGNORE / upserts in one transaction per batch, so the samples a restart reads
again (those after the last checkpoint) leave the database as one uninterrupted run would.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

SCHEMA = """
CREATE TABLE IF NOT EXISTS events (
    key TEXT PRIMARY KEY,          -- seq:event:pump:method, unique per event
    seq INTEGER NOT NULL,          -- the record (line or message) it came from, from 0
    event TEXT NOT NULL,
    pump TEXT,                     -- NULL for a line that named no pump
    step INTEGER,                  -- the pump's step, from 0 (NULL: no step)
    time TEXT,                     -- the sample's time as the stream wrote it
    method TEXT,                   -- MM, SVM or SVM-MM (alarm events)
    alpha_p REAL,
    state TEXT,                    -- the state held after the event (alarm events)
    previous TEXT,                 -- the state held before it
    p REAL,                        -- the held state's probability
    detail TEXT NOT NULL           -- the whole event as JSON
);
CREATE INDEX IF NOT EXISTS events_pump ON events (pump, seq);
CREATE TABLE IF NOT EXISTS pumps (
    pump TEXT PRIMARY KEY,
    seq INTEGER NOT NULL,          -- the last record of this pump taken in
    step INTEGER,                  -- steps filtered
    time TEXT,                     -- the last sample's time
    held TEXT NOT NULL,            -- JSON {method label: {state, p}} of the event methods
    alarms INTEGER NOT NULL,       -- alarms raised so far (event methods)
    samples_dropped INTEGER NOT NULL,
    misfit INTEGER NOT NULL,       -- 1 while model_misfit holds
    status TEXT NOT NULL           -- checking units, active, or refused (wrong units)
);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
"""


class History:
    def __init__(self, path: Path, states: tuple[str, ...], probabilities: bool):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(SCHEMA)
        self.states = states
        self.probabilities = probabilities
        if probabilities:
            columns = ", ".join(f'"p_{s}" REAL' for s in states)
            self.db.execute(f"CREATE TABLE IF NOT EXISTS probabilities (pump TEXT NOT NULL, step INTEGER NOT NULL, "
                            f"time TEXT, method TEXT NOT NULL, alpha_p REAL NOT NULL, state TEXT NOT NULL, "
                            f"held TEXT NOT NULL, {columns}, PRIMARY KEY (pump, step, method, alpha_p))")
        self.db.execute("INSERT OR IGNORE INTO meta VALUES ('states', ?)", (json.dumps(list(states)),))
        self.db.commit()

    def last_seq(self) -> int:
        """The last record whose events are stored (−1: none)."""
        row = self.db.execute("SELECT MAX(seq) FROM events").fetchone()
        return -1 if row[0] is None else int(row[0])

    def stored(self, events: list[dict]) -> set[str]:
        """The keys of ``events`` that the history holds already."""
        keys = [event_key(e) for e in events]
        found: set[str] = set()
        for i in range(0, len(keys), 500):   # SQLite's bound on a statement's parameters
            part = keys[i:i + 500]
            found.update(k for (k,) in self.db.execute(
                f"SELECT key FROM events WHERE key IN ({', '.join('?' * len(part))})", part))
        return found

    def write(self, events: list[dict], probabilities: list[tuple], pumps: list[tuple]) -> None:
        """One batch, in one transaction."""
        with self.db:
            self.db.executemany(
                "INSERT OR IGNORE INTO events VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                [(event_key(e), e["seq"], e["event"],
                  e["pump"], e["step"], None if e["time"] is None else str(e["time"]), e.get("method"),
                  e.get("alpha_p"), e.get("state"), e.get("previous"), e.get("p"),
                  json.dumps(e, ensure_ascii=False)) for e in events])
            if probabilities and self.probabilities:
                state_of = ("unknown", *self.states)
                self.db.executemany(
                    f"INSERT OR IGNORE INTO probabilities VALUES ({', '.join('?' * (7 + len(self.states)))})",
                    [(*r[:5], state_of[r[5] + 1], state_of[r[6] + 1], *r[7:]) for r in probabilities])
            self.db.executemany("INSERT INTO pumps VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT(pump) DO UPDATE SET "
                                "seq=excluded.seq, step=excluded.step, time=excluded.time, held=excluded.held, "
                                "alarms=excluded.alarms, samples_dropped=excluded.samples_dropped, "
                                "misfit=excluded.misfit, status=excluded.status", pumps)

    def close(self) -> None:
        self.db.close()


def event_key(e: dict) -> str:
    """An event's key in the history: the same event of a record re-read after a restart
    has the same key."""
    return f"{e['seq']}:{e['event']}:{e['pump'] or ''}:{e.get('method', '')}{e.get('alpha_p', '')}"


def report(path: Path) -> list[dict]:
    """Each pump's state now (the ``pumps`` table), with its last alarm event."""
    path = Path(path)
    if not path.is_file():
        from pumpdiag_cli.errors import InputError

        raise InputError(f"history not found: {path}")
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        rows = db.execute("SELECT pump, seq, step, time, held, alarms, samples_dropped, misfit, status FROM pumps "
                          "ORDER BY pump").fetchall()
        out = []
        for pump, seq, step, time, held, alarms, dropped, misfit, status in rows:
            last = db.execute("SELECT detail FROM events WHERE pump = ? AND event IN ('alarm_raised', 'held_changed', "
                              "'alarm_cleared') ORDER BY seq DESC LIMIT 1", (pump,)).fetchone()
            out.append({"pump": pump, "step": step, "time": time, "held": json.loads(held), "alarms": alarms,
                        "samples_dropped": dropped, "misfit": bool(misfit), "status": status,
                        "last_alarm_event": json.loads(last[0]) if last else None})
    except sqlite3.DatabaseError as exc:
        from pumpdiag_cli.errors import InputError

        raise InputError(f"{path}: not a pumpdiag monitor history ({exc})") from None
    finally:
        db.close()
    return out
