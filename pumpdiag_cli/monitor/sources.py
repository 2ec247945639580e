"""Where a stream's lines come from: stdin, a file that is still being written (``--follow``,
as ``tail -F``), or an MQTT broker (the ``mqtt`` extra, paho-mqtt).

Each source is an iterator of :class:`Chunk`: the complete lines that arrived together (one
read or the messages waiting), and the position after them, which a checkpoint keeps so
that a restart reads on from there. An empty chunk is a tick (nothing arrived within
:data:`TICK` seconds): the caller checks its clock and its signals.
"""

from __future__ import annotations

import os
import queue
import select
import time
from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

from pumpdiag_cli.errors import InputError

TICK = 0.2           # seconds a read waits before it returns an empty chunk
READ_BYTES = 1 << 16


class Chunk(NamedTuple):
    lines: list[tuple[str, str | None]]   # (line, the pump its topic names, or None)
    position: dict                        # where the source stands after these lines
    #: indices of ``lines`` from messages the broker sent again (MQTT's DUP flag: sent
    #: before, on this or an earlier connection, and perhaps taken in already)
    redelivered: frozenset = frozenset()


def _take(buffer: bytes, limit: int) -> tuple[list[str], bytes, int]:
    """Up to ``limit`` complete lines of ``buffer``, the rest, and the bytes the lines took."""
    end = -1
    for _ in range(limit):
        nxt = buffer.find(b"\n", end + 1)
        if nxt < 0:
            break
        end = nxt
    if end < 0:
        return [], buffer, 0
    done = buffer[:end + 1]
    lines = [line.decode("utf-8", errors="replace").rstrip("\r") for line in done[:-1].split(b"\n")]
    return lines, buffer[end + 1:], len(done)


def stdin_source(fd: int, offset: int = 0, stop=lambda: False, limit: int = 1024) -> Iterator[Chunk]:
    """Lines of a pipe or file on ``fd``; a restart with ``offset`` first skips the bytes a
    checkpoint says were read (the same recording piped in again goes on where it stopped)."""
    skip, consumed, buffer = offset, offset, b""
    while not stop():
        ready, _, _ = select.select([fd], [], [], TICK)
        if not ready:
            yield Chunk([], {"kind": "stdin", "offset": consumed})
            continue
        data = os.read(fd, READ_BYTES)
        if not data:
            break
        if skip:
            cut = min(skip, len(data))
            data, skip = data[cut:], skip - cut
            if not data:
                continue
        buffer += data
        while not stop():
            lines, buffer, used = _take(buffer, limit)
            if not lines:
                break
            consumed += used
            yield Chunk([(line, None) for line in lines], {"kind": "stdin", "offset": consumed})
    if buffer and not stop():   # a last line without its newline
        consumed += len(buffer)
        yield Chunk([(buffer.decode("utf-8", errors="replace"), None)], {"kind": "stdin", "offset": consumed})


def follow_source(path: Path, position: dict | None = None, idle_exit: float = 0.0,
                  stop=lambda: False, limit: int = 1024) -> Iterator[Chunk]:
    """A file that is being written, as ``tail -F`` follows it: from the checkpoint's
    offset (same file: same inode), from the start after truncation, and on a rotation the
    old file's last lines and then the new file from its start. Ends after ``idle_exit``
    seconds without a new line (0: never)."""
    path = Path(path)
    handle, inode, offset, buffer = None, None, 0, b""
    if position and position.get("kind") == "follow":
        inode, offset = position.get("inode"), int(position.get("offset", 0))
    last_data = time.monotonic()
    while not stop():
        if handle is None:
            try:
                handle = open(path, "rb")
            except FileNotFoundError:
                if idle_exit and time.monotonic() - last_data > idle_exit:
                    return
                time.sleep(TICK)
                yield Chunk([], {"kind": "follow", "inode": inode, "offset": offset})
                continue
            now = os.fstat(handle.fileno()).st_ino
            if now != inode:
                inode, offset, buffer = now, 0, b""
            handle.seek(offset)
        lines, rest, used = _take(buffer, limit)
        if lines:
            buffer = rest
            offset += used
            yield Chunk([(line, None) for line in lines], {"kind": "follow", "inode": inode, "offset": offset})
            continue
        data = handle.read(READ_BYTES)
        if data:
            last_data = time.monotonic()
            buffer += data
            continue
        try:   # at the end: rotated (another inode at the path) or truncated (shorter than read)?
            st = os.stat(path)
        except FileNotFoundError:
            st = None
        if st is not None and st.st_ino != inode:
            handle.close()
            handle = None          # the old file was read to its end: the new one from its start
            continue
        if st is not None and st.st_size < offset + len(buffer):
            handle.seek(0)
            offset, buffer = 0, b""
            continue
        if idle_exit and time.monotonic() - last_data > idle_exit:
            if buffer:   # the file ended without a newline after its last line
                offset += len(buffer)
                yield Chunk([(buffer.decode("utf-8", errors="replace"), None)],
                            {"kind": "follow", "inode": inode, "offset": offset})
            break
        time.sleep(TICK)
        yield Chunk([], {"kind": "follow", "inode": inode, "offset": offset})
    if handle is not None:
        handle.close()


class Chunks:
    """A source's chunks with ``ack(chunk)``: what the consumer calls once a chunk is taken in
    (its events written, or with ``--state`` its checkpoint). Only the MQTT source
    acknowledges; the others have nothing to say. ``window``: how many messages the source
    may be sent without acknowledging them (its Receive Maximum); ``close`` ends the
    connection after the acknowledgements."""

    def __init__(self, chunks: Iterator[Chunk], ack=lambda chunk: None, window: int = 0,
                 shutdown=lambda: None):
        self._chunks, self.ack, self.window, self._shutdown = chunks, ack, window, shutdown

    def __iter__(self):
        return self._chunks

    def close(self) -> None:
        try:
            self._chunks.close()
        finally:
            self._shutdown()


#: The Receive Maximum the MQTT source connects with (MQTT v5): the broker sends at most
#: this many QoS 1 messages before it waits for their acknowledgements. Mosquitto honours it
#: above its ``max_inflight_messages`` (20 by default, which is what an MQTT 3.1.1 client gets).
RECEIVE_MAXIMUM = 1000


def mqtt_source(url: str, topic: str, client_id: str, idle_exit: float = 0.0, stop=lambda: False,
                log=lambda _: None, limit: int = 1024) -> Chunks:
    """Messages of an MQTT broker (``mqtt://host:port``), QoS 1 in a persistent session
    (MQTT v5, ``client_id``, clean start off, a session that never expires, Receive Maximum
    :data:`RECEIVE_MAXIMUM`): what arrives while the monitor is down waits on the
    broker. A message is acknowledged only once its chunk is taken in (``Chunks.ack``), so
    what was received but not yet taken in when the monitor stops (a signal) is sent again.
    Message ids belong to a connection: a message received on an earlier connection is not
    acknowledged on a later one (the id may name another message there); a broker that kept
    the session sends it again, flagged DUP, and :attr:`Chunk.redelivered` names its lines
    (the consumer skips those it has taken in already). A message's payload is one or more JSON lines; a topic ``…/<pump>/…`` matched by a ``+``
    of ``topic`` names the pump of lines that name none. A lost connection is reconnected
    with backoff (1 s doubling to 30 s)."""
    try:
        import paho.mqtt.client as mqtt
    except ImportError:
        raise InputError("--source mqtt://… needs paho-mqtt: pip install 'pumpdiag[mqtt]'") from None
    host, port = _broker(url)
    plus = [i for i, part in enumerate(topic.split("/")) if part == "+"]
    inbox: queue.Queue = queue.Queue()
    connection = [0]          # which connection (1, 2, …) the messages arrive on
    from paho.mqtt.packettypes import PacketTypes
    from paho.mqtt.properties import Properties

    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, protocol=mqtt.MQTTv5,
                         manual_ack=True)
    client.reconnect_delay_set(1, 30)
    connect = Properties(PacketTypes.CONNECT)
    connect.ReceiveMaximum = RECEIVE_MAXIMUM
    connect.SessionExpiryInterval = 0xFFFFFFFF   # the session outlives the connection (never expires)

    def on_connect(c, userdata, flags, reason, properties):
        if not reason.is_failure:
            connection[0] += 1
            c.subscribe(topic, qos=1)
        resumed = " (session resumed)" if not reason.is_failure and flags.session_present else ""
        log(f"mqtt: connected to {host}:{port} ({reason}){resumed}")

    def on_message(c, userdata, message):
        inbox.put((message.topic, message.payload, message.mid, message.qos, bool(message.dup), connection[0]))

    def on_subscribe(c, userdata, mid, reasons, properties):
        # from here on the broker keeps what is published for this session: a publisher
        # started before this line may have sent messages no subscription took
        failed = [r for r in reasons if r.is_failure]
        log(f"mqtt: subscribed to {topic}" + (f" (refused: {failed[0]})" if failed else ""))

    client.on_connect = on_connect
    client.on_message = on_message
    client.on_subscribe = on_subscribe
    client.on_disconnect = lambda c, u, flags, reason, properties: log(f"mqtt: disconnected ({reason}); reconnecting")
    client.connect_async(host, port, keepalive=30, clean_start=False, properties=connect)
    client.loop_start()

    def chunks() -> Iterator[Chunk]:
        received, last_data = 0, time.monotonic()
        while not stop():
            try:
                first = inbox.get(timeout=TICK)
            except queue.Empty:
                if idle_exit and received and time.monotonic() - last_data > idle_exit:
                    break
                yield Chunk([], {"kind": "mqtt", "client_id": client_id, "messages": received})
                continue
            messages = [first]
            while len(messages) < limit:
                try:
                    messages.append(inbox.get_nowait())
                except queue.Empty:
                    break
            lines, again = [], []
            for name, payload, _, _, dup, _ in messages:
                parts = name.split("/")
                pump = parts[plus[0]] if plus and len(parts) > plus[0] else None
                new = [(line, pump) for line in payload.decode("utf-8", errors="replace").splitlines()]
                if dup:
                    again += range(len(lines), len(lines) + len(new))
                lines += new
            received += len(messages)
            last_data = time.monotonic()
            yield Chunk(lines, {"kind": "mqtt", "client_id": client_id, "messages": received,
                                "acks": [(mid, qos, on) for _, _, mid, qos, _, on in messages]},
                        frozenset(again))

    def ack(chunk: Chunk) -> None:
        for mid, qos, on in chunk.position.get("acks", ()):
            if qos and on == connection[0]:
                client.ack(mid, qos)

    def shutdown() -> None:
        client.disconnect()   # queued after the acknowledgements; the network thread sends both
        client.loop_stop()

    return Chunks(chunks(), ack, RECEIVE_MAXIMUM, shutdown)


def _broker(url: str) -> tuple[str, int]:
    rest = url.split("://", 1)[1]
    host, _, port = rest.partition(":")
    try:
        return host or "127.0.0.1", int(port.split("/")[0]) if port else 1883
    except ValueError:
        raise InputError(f"--source {url}: the port must be a number (mqtt://host:port)") from None
