"""The serve loop: telemetry in (localhost UDP/TCP or a replay file), records out.

``flight-bundle serve BUNDLE --telemetry SOURCE --exchange DIR --outbox DIR``

SOURCE is ``udp:PORT`` or ``tcp:PORT`` (bound to 127.0.0.1, as the host bus computer sends;
``udp:0.0.0.0:PORT`` binds every interface, for a container whose port is published) or
the path of a telemetry file to replay (``.csv`` or JSON lines). Each datagram or line is one
record. Each cycle translates, infers, recommends and hands the records to the sink; a command
record (autonomous action) is also sent back to the sender (UDP datagram or TCP line) so the
host bus computer can execute it; a command approved by an operator (an ``approval`` update,
taken between cycles) is sent to the sender of the latest record. A bad record never stops
the loop; SIGTERM (or SIGINT) stops it
cleanly between cycles, closing the sink.

Input is bounded (:data:`~flight_bundle.records.MAX_RECORD_BYTES` per datagram, line or file
line; a longer TCP line is refused once and skipped to its newline) and every refusal is
counted by reason. Datagrams the kernel drops because the socket's receive queue is full are
counted from the socket's own statistics (``SO_RXQ_OVFL``: the drop count rides on each
datagram received), so the bus computer's packets need no sequence number; drops before the
socket (on the sender, on a link) are not seen here.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import selectors
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

from flight_bundle.bundle import load_bundle
from flight_bundle.recommend import EventRecord, approved_text, operator_text
from flight_bundle.records import (
    MAX_RECORD_BYTES,
    RefusedRecordError,
    file_records,
    parse_json_record,
)
from flight_bundle.runtime import Runtime
from flight_bundle.sink import Sink, open_sink
from flight_bundle.updates.watcher import make_hook
from schemas.errors import PipelineError, TelemetryError

_SOCKET = re.compile(r"^(udp|tcp):(?://)?(?:(localhost|127\.0\.0\.1|0\.0\.0\.0)(?::))?(\d{1,5})$")
POLL_S = 0.2
#: Linux socket option that attaches the socket's drop count to each datagram received.
SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)
#: [bytes] Receive buffer asked for the UDP socket (room for a burst of datagrams).
UDP_RECEIVE_BUFFER = 4 * 1024 * 1024
#: [s] Shortest interval between two heartbeat writes.
HEARTBEAT_EVERY_S = 5.0


@dataclass(frozen=True)
class Source:
    """Where telemetry comes from: ``kind`` is ``udp``, ``tcp`` or ``file``."""

    kind: str
    port: int | None = None
    path: Path | None = None
    host: str = "127.0.0.1"

    def __str__(self) -> str:
        if self.port is None:
            return str(self.path)
        if self.host == "127.0.0.1":
            return f"{self.kind}:{self.port}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_source(text: str) -> Source:
    """``udp:5005``, ``tcp:localhost:5006``, or a file path.

    Raises:
        TelemetryError: a socket source that is not on localhost, or a missing file.
    """
    match = _SOCKET.match(text.strip())
    if match:
        port = int(match.group(3))
        if port > 65535:
            raise TelemetryError(
                f"--telemetry {text!r}: port {port} is out of range 0-65535 (0: any free port)"
            )
        host = "0.0.0.0" if match.group(2) == "0.0.0.0" else "127.0.0.1"  # noqa: S104 - opt-in
        return Source(kind=match.group(1), port=port, host=host)
    if text.startswith(("udp:", "tcp:")):
        raise TelemetryError(
            f"--telemetry {text!r}: expected udp:PORT or tcp:PORT on localhost "
            "(the bus computer sends to 127.0.0.1), e.g. udp:5005, or udp:0.0.0.0:PORT in a "
            "container with a published port"
        )
    path = Path(text)
    if not path.is_file():
        raise TelemetryError(
            f"--telemetry {text!r}: no such telemetry file; expected udp:PORT, tcp:PORT or a "
            ".csv / .jsonl file to replay"
        )
    return Source(kind="file", path=path)


class Server:
    """Runs the loop for one source until it ends (file), ``stop()`` is called, or SIGTERM.

    Args:
        runtime: The runtime (policy, translator, config, sink).
        source: Where telemetry comes from.
        max_cycles: Stop after this many cycles (None: no limit).
        on_ready: Called with the bound port once a socket listens (tests, the emulator).
        heartbeat: File rewritten (atomically, at most every few seconds) while the loop is
            alive, for the container's health check (``flight-bundle health``).
    """

    def __init__(
        self,
        runtime: Runtime,
        source: Source,
        max_cycles: int | None = None,
        on_ready: Callable[[int], None] | None = None,
        heartbeat: Path | None = None,
    ):
        self.runtime = runtime
        self.source = source
        self.max_cycles = max_cycles
        self.on_ready = on_ready
        self.heartbeat = heartbeat
        self._last_beat = float("-inf")
        self._stop = threading.Event()
        #: Sends one command to the bus computer that sent the latest record (None: nobody to
        #: answer, e.g. a replayed file).
        self._reply: Callable[[bytes], None] | None = None

    def stop(self, *_args) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set() or (
            self.max_cycles is not None and self.runtime.stats.cycles >= self.max_cycles
        )

    def run(self) -> None:
        rt = self.runtime
        rt.event("start", {"source": str(self.source), "version": rt.parts.version})
        try:
            {"file": self._file, "udp": self._udp, "tcp": self._tcp}[self.source.kind]()
        finally:
            rt.note_dropped(rt.stats.dropped, flush=True)
            self._beat(force=True)  # the final counts
            detail = rt.health()
            rt.event("stop", {"cycles": detail["cycles"], "reason": self._reason()})
            rt.sink.close()

    def _reason(self) -> str:
        if self._stop.is_set():
            return "signal"
        if self.max_cycles is not None and self.runtime.stats.cycles >= self.max_cycles:
            return "max_cycles"
        return "end of telemetry"

    def _one(self, record: Mapping[str, object] | PipelineError) -> EventRecord | None:
        """One cycle, then the hooks. Returns the command record, if any."""
        rec = self.runtime.cycle(record)
        self._idle()
        return rec.command

    def _idle(self) -> None:
        """Between cycles (or while no telemetry arrives): hooks, commands decided by them
        (approved ones) to the bus computer, then the heartbeat."""
        self.runtime.between_cycles()
        outgoing = self.runtime.outgoing
        while outgoing:
            command = outgoing.popleft()
            if self._reply is not None:
                with contextlib.suppress(OSError):  # the outbox has the command anyway
                    self._reply(json.dumps(command).encode())
        self._beat()

    def _beat(self, force: bool = False) -> None:
        """Rewrite the heartbeat file (at most every :data:`HEARTBEAT_EVERY_S` unless forced)."""
        if self.heartbeat is None or (
            not force and time.monotonic() - self._last_beat < HEARTBEAT_EVERY_S
        ):
            return
        self._last_beat = time.monotonic()
        s = self.runtime.stats
        beat = {"time_unix": time.time(), "pid": os.getpid(), "source": str(self.source),
                "cycles": s.cycles, "recommendations": s.recommendations, "refused": s.refused,
                "refused_by_reason": s.refused_by_reason, "dropped": s.dropped,
                "columns_refused": s.columns_refused}
        try:
            self.heartbeat.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.heartbeat.with_name(self.heartbeat.name + ".tmp")
            tmp.write_text(json.dumps(beat))
            os.replace(tmp, self.heartbeat)
        except OSError as exc:  # a full or read-only disk must not stop the loop
            self.runtime.event("heartbeat_error", {"path": str(self.heartbeat), "error": str(exc)})

    def _file(self) -> None:
        source = str(self.source.path)

        def on_header(problems):
            self.runtime.note_header(source, problems)

        for record in file_records(self.source.path, on_header=on_header):
            if self.stopping:
                return
            self._one(record)

    def _udp(self) -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_RXQ_OVFL, 1)
                counting = True
            except OSError as exc:  # not Linux: drops cannot be counted here, and we say so
                counting = False
                self.runtime.event("input_dropped", {"total": None, "error": str(exc)})
            with contextlib.suppress(OSError):  # the kernel caps it at net.core.rmem_max
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER)
            sock.bind((self.source.host, self.source.port))
            sock.settimeout(POLL_S)
            if self.on_ready:
                self.on_ready(sock.getsockname()[1])
            ancillary = socket.CMSG_SPACE(4) if counting else 0
            while not self.stopping:
                try:
                    data, anc, _flags, sender = sock.recvmsg(MAX_RECORD_BYTES + 1, ancillary)
                except TimeoutError:
                    self._idle()
                    continue
                for level, kind, value in anc:
                    if level == socket.SOL_SOCKET and kind == SO_RXQ_OVFL and len(value) >= 4:
                        self.runtime.note_dropped(int.from_bytes(value[:4], sys.byteorder))
                self._reply = lambda data, to=sender: sock.sendto(data, to)  # type: ignore[misc]
                command = self._one(_parse(data))
                if command is not None:
                    with contextlib.suppress(OSError):  # the outbox has the command anyway
                        sock.sendto(json.dumps(command).encode(), sender)

    def _tcp(self) -> None:
        sel = selectors.DefaultSelector()
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as server:
            server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            server.bind((self.source.host, self.source.port))
            server.listen()
            server.setblocking(False)
            sel.register(server, selectors.EVENT_READ, None)
            if self.on_ready:
                self.on_ready(server.getsockname()[1])
            framers: dict[socket.socket, LineFramer] = {}
            try:
                while not self.stopping:
                    events = sel.select(timeout=POLL_S)
                    if not events:
                        self._idle()
                    for key, _ in events:
                        if key.fileobj is server:
                            conn, _addr = server.accept()
                            conn.setblocking(False)
                            sel.register(conn, selectors.EVENT_READ, None)
                            framers[conn] = LineFramer()
                            continue
                        conn = key.fileobj
                        try:
                            data = conn.recv(65536)
                        except OSError:
                            data = b""
                        framer = framers[conn]
                        if not data:  # closed: a last line without its newline still counts
                            for line in framer.close():
                                self._one(_parse(line) if isinstance(line, bytes) else line)
                            sel.unregister(conn)
                            framers.pop(conn, None)
                            conn.close()
                            self._reply = None
                            continue
                        self._reply = lambda data, c=conn: c.sendall(data + b"\n")  # type: ignore[misc]
                        for line in framer.feed(data):
                            if self.stopping:
                                break
                            if isinstance(line, RefusedRecordError):
                                self._one(line)
                                continue
                            command = self._one(_parse(line))
                            if command is not None:
                                # the sender may have gone away; the outbox has the command
                                with contextlib.suppress(OSError):
                                    conn.sendall(json.dumps(command).encode() + b"\n")
            finally:
                for conn in list(framers):
                    conn.close()
                sel.close()


def _parse(data: bytes) -> dict[str, object] | TelemetryError:
    try:
        return parse_json_record(data)
    except TelemetryError as exc:
        return exc


class LineFramer:
    """A TCP stream -> its lines, each at most :data:`MAX_RECORD_BYTES`; a longer line is one
    refusal (never more buffered than the limit: its bytes are skipped to the newline)."""

    def __init__(self):
        self._buf = bytearray()
        self._skipping = False  # inside a line already refused

    def feed(self, data: bytes) -> Iterator[bytes | RefusedRecordError]:
        """The complete lines ``data`` ends (blank lines are not records)."""
        buf = self._buf
        buf.extend(data)
        while True:
            end = buf.find(b"\n")
            if end < 0:
                if len(buf) > MAX_RECORD_BYTES:
                    buf.clear()
                    if not self._skipping:
                        self._skipping = True
                        yield _too_long()
                return
            line = bytes(buf[:end])
            del buf[: end + 1]
            if self._skipping:
                self._skipping = False
            elif len(line) > MAX_RECORD_BYTES:
                yield _too_long()
            elif line.strip():
                yield line

    def close(self) -> Iterator[bytes | RefusedRecordError]:
        """What the stream left after its last newline, as a last line."""
        if not self._skipping and self._buf.strip():
            yield from self.feed(b"\n")
        self._buf.clear()


def _too_long() -> RefusedRecordError:
    return RefusedRecordError(
        "too_large", f"telemetry: TCP line longer than {MAX_RECORD_BYTES} bytes; refused and "
        "skipped to its newline"
    )


def serve(
    bundle_path: Path,
    telemetry: str,
    outbox: Path,
    exchange: Path | None = None,
    sink: Sink | None = None,
    max_cycles: int | None = None,
    install_signals: bool = True,
    on_ready: Callable[[int], None] | None = None,
    log: Callable[[str], None] | None = None,
    outbox_format: str = "ccsds",
    operator: Callable[[str], None] | None = None,
    heartbeat: Path | None = None,
) -> Runtime:
    """Load the bundle and run the serve loop until the source ends or a signal stops it.

    Raises:
        BundleError: the bundle fails verification (before anything is served).
        TelemetryError: the telemetry source is malformed.

    ``outbox_format`` is ``ccsds`` (downlink packets, the default) or ``jsonl`` (JSON lines,
    readable while the loop runs: for debugging). ``log`` receives each health line;
    ``operator`` each cycle's operator text (action, probabilities, instructions) and each
    command an operator's approval gave;
    ``heartbeat`` is the file the container's health check reads.
    """
    bundle = load_bundle(bundle_path)
    source = parse_source(telemetry)
    if sink is None:
        sink = open_sink(outbox, bundle, outbox_format)
    runtime = Runtime(bundle, sink)
    runtime.log = log
    if operator is not None:
        runtime.observers.append(lambda rec: operator(operator_text(rec)))
        runtime.approved_observers.append(lambda cmd: operator(approved_text(cmd)))
    if exchange is not None:
        _attach_updates(runtime, Path(exchange))
    server = Server(runtime, source, max_cycles=max_cycles, on_ready=on_ready, heartbeat=heartbeat)
    if install_signals and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, server.stop)
        signal.signal(signal.SIGINT, server.stop)
    server.run()
    return runtime


def _attach_updates(runtime: Runtime, exchange: Path) -> None:
    """Register the update watcher's hook; an unusable exchange directory is an event, and the
    loop serves without updates."""
    try:
        runtime.hooks.append(make_hook(runtime, exchange))
    except PipelineError as exc:
        runtime.event("updates", {"exchange": str(exchange), "error": str(exc)})


def check_heartbeat(path: Path, max_age_s: float) -> str:
    """Read the serve loop's heartbeat; return a one-line status.

    Raises:
        TelemetryError: no heartbeat, an unreadable one, or one older than ``max_age_s``.
    """
    try:
        beat = json.loads(Path(path).read_text())
        age = time.time() - float(beat["time_unix"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise TelemetryError(f"{path}: no readable heartbeat from the serve loop ({exc})") from exc
    if age > max_age_s:
        raise TelemetryError(
            f"{path}: last heartbeat {age:.0f} s ago, more than {max_age_s:.0f} s (serve loop stuck?)"
        )
    reasons = beat.get("refused_by_reason") or {}
    by_reason = (" (" + ", ".join(f"{k} {v}" for k, v in sorted(reasons.items())) + ")"
                 if isinstance(reasons, dict) and reasons else "")
    return (f"healthy: heartbeat {age:.0f} s ago, {beat.get('cycles')} cycles, "
            f"{beat.get('refused')} refused{by_reason}, {beat.get('dropped', 0)} dropped, "
            f"source {beat.get('source')}")
