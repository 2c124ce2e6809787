"""Watching a flight: live view and replay over the Foxglove WebSocket protocol, real-time pacing.

A viewer (Foxglove, or Lichtblick with ``foxglove.sdk.v1`` support) connects to a WebSocket
server of the foxglove-sdk and sees the same channels as the MCAP log (recorder module
docstring): ``/<instance>/outputs``, ``/<instance>/inputs``, ``/tf``, ``/scene``,
``/path/flown``, ``/path/desired``, ``/log``, JSON-encoded with the same JSON Schemas.

- :class:`LiveSink` implements mcap's ``Writer`` interface on top of that server; the recorder
  fans every message out to it (``run_scenario(..., sinks=[sink])``). Each message keeps its
  ``log_time``, the simulation time in integer nanoseconds from the start of the run, and the
  server advertises the ``time`` capability and broadcasts simulation time, so that the
  viewer's clock follows the simulation, not the wall clock.
- :class:`RealtimePacer` is an observer that keeps simulated time from running ahead of wall
  time (times a speed factor) and counts how far behind it fell when the run could not keep up.
- :func:`replay` publishes a recorded MCAP file (finished or not) through a :class:`LiveSink`,
  paced by the messages' ``log_time``.

Command line (this module registers it; ``cosim.cli`` calls :func:`add_cli`,
:func:`add_run_options` and :func:`live_sinks_and_observers`)::

    cosim run SCENARIO ... [--live] [--realtime] [--host H] [--port P] [--live-wait S] [--live-linger S]
    cosim replay FILE.mcap [--speed X] [--host H] [--port P] [--loop] [--wait S] [--linger S]

The server listens on 127.0.0.1 (loopback) unless ``--host`` says otherwise; port 8765 is the
viewers' default, 0 picks a free port (the address is printed on stderr). A live run does not
wait for a viewer unless ``--live-wait S`` is given: then the first message waits up to S
seconds for a client to subscribe to a channel (channels are advertised as soon as the run
starts, so the viewer can subscribe). After the run the server keeps serving while a viewer is
subscribed, up to ``--live-linger S`` (1 s), so that what is queued for it arrives; then it stops
(the viewer keeps what it received). Messages produced while no client is subscribed are not
kept; each client has a bounded queue (``backlog`` messages) and loses the oldest messages when
it cannot keep up with a run that is faster than real time (use ``--realtime``).

``python -m cosim.live run|replay ...`` runs the same two commands without ``cosim.cli``.

The foxglove-sdk package is imported only when a server is started (:class:`LiveError` names
it when missing). Library code here never prints; :func:`live_sinks_and_observers` and the
command functions are the command line's and write to stderr/stdout.
"""

from __future__ import annotations

import argparse
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from . import master as _master
from .master import NS, Execution, Observer, Slot

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "LiveError",
    "LiveSink",
    "RealtimePacer",
    "ReplayResult",
    "replay",
    "add_cli",
    "add_run_options",
    "live_sinks_and_observers",
]

#: Loopback only, unless the user asks for another address.
DEFAULT_HOST = "127.0.0.1"
#: The port Foxglove and Lichtblick propose for a Foxglove WebSocket connection.
DEFAULT_PORT = 8765
#: WebSocket subprotocol the foxglove-sdk server accepts (``foxglove.websocket.v1`` is refused).
SUBPROTOCOL = "foxglove.sdk.v1"

EXIT_USAGE = 2


class LiveError(RuntimeError):
    """The live server cannot be started (foxglove-sdk missing, address in use or invalid)."""


def _stop_requested() -> str | None:
    """The reason of a pending stop request (``cosim.master.request_stop``: SIGINT, SIGTERM)."""
    pending = getattr(_master, "_stop_request", None)
    return pending[-1] if pending else None


def _sdk():
    """The foxglove module and its ``Capability`` enum, or MissingExtra naming the 'live' extra."""
    try:
        import foxglove
        from foxglove.websocket import Capability, ServerListener
    except ImportError as e:  # pragma: no cover - depends on the environment
        from .extras import MissingExtra

        raise MissingExtra("live", str(e)) from None
    return foxglove, Capability, ServerListener


def _listener_class(base):
    class _Listener(base):
        """Counts subscriptions; ``subscribed`` is set at the first one (server thread)."""

        def __init__(self):
            self.subscribed = threading.Event()
            self.clients: set[int] = set()
            self.active: set[tuple[int, int]] = set()  # (client, channel) subscribed now

        def on_subscribe(self, client, channel) -> None:
            self.clients.add(client.id)
            self.active.add((client.id, channel.id))
            self.subscribed.set()

        def on_unsubscribe(self, client, channel) -> None:  # also when a client disconnects
            self.active.discard((client.id, channel.id))

        def on_client_advertise(self, client, channel) -> None:
            return None

        def on_client_unadvertise(self, client, client_channel_id) -> None:
            return None

        def on_message_data(self, client, client_channel_id, data) -> None:
            return None

        def on_get_parameters(self, client, param_names, request_id=None):
            return []

        def on_set_parameters(self, client, parameters, request_id=None):
            return parameters

        def on_parameters_subscribe(self, param_names) -> None:
            return None

        def on_parameters_unsubscribe(self, param_names) -> None:
            return None

        def on_connection_graph_subscribe(self) -> None:
            return None

        def on_connection_graph_unsubscribe(self) -> None:
            return None

    return _Listener


class LiveSink:
    """mcap's ``Writer`` interface on a foxglove-sdk WebSocket server (the live view).

    The server is started by the constructor (so that its address is known before the run) and
    stopped by :meth:`close`. Life cycle, as the recorder calls it: ``start`` ->
    ``register_schema`` / ``register_channel`` (each channel becomes a server channel with the
    same topic, message encoding and schema) -> ``add_message`` (logged with ``log_time``, which
    is simulation time) / ``flush`` -> ``finish``; then :meth:`close`. ``start`` may be called
    again for another run on the same server (the previous channels are closed).

    Simulation time is broadcast (``time`` capability) whenever a message's ``log_time`` is at
    least ``time_interval`` past the last broadcast time, and at every ``flush`` and ``finish``;
    it never goes backwards except through :meth:`rewind`.

    Parameters
    ----------
    host : str
        Address to listen on; default loopback.
    port : int
        TCP port; 0 picks a free one (see :attr:`port`).
    wait : float or None
        Seconds the first message waits for a client to subscribe to a channel (0: do not
        wait; None: wait until one does).
    settle : float
        Seconds waited after the first subscription, so that a viewer's further subscriptions
        land before the data starts.
    time_interval : float
        Simulated seconds between time broadcasts driven by messages.
    backlog : int
        Messages queued per client before the oldest are dropped (slow client).
    name : str
        Server name shown by the viewer.

    Raises
    ------
    LiveError
        If foxglove-sdk is missing or the server cannot listen on ``host:port``.

    Attributes
    ----------
    port : int
        The port the server listens on.
    messages : int
        Messages logged to the server since the last ``start``.
    time_ns : int
        Last simulation time broadcast [ns].
    skipped_topics : list of str
        Channels that could not be published (a non-JSON encoding without a schema).
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        wait: float | None = 0.0,
        settle: float = 0.3,
        time_interval: float = 0.01,
        backlog: int = 10_000,
        name: str = "quadcopter-cosim",
    ):
        if wait is not None and not (math.isfinite(wait) and wait >= 0):
            raise ValueError(f"wait = {wait!r} s must be >= 0 (or None: until a client subscribes)")
        if not (math.isfinite(time_interval) and time_interval > 0):
            raise ValueError(f"time_interval = {time_interval!r} s must be > 0")
        foxglove, capability, listener_base = _sdk()
        self._fg = foxglove
        self.host = host
        self.wait = wait
        self.settle = settle
        self.time_interval_ns = round(time_interval * NS)
        self._context = foxglove.Context()
        self._listener = _listener_class(listener_base)()
        try:
            self._server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                capabilities=[capability.Time],
                server_listener=self._listener,
                context=self._context,
                message_backlog_size=backlog,
            )
        except (RuntimeError, OSError, OverflowError, ValueError, TypeError) as e:
            raise LiveError(
                f"cannot serve the live view on {host}:{port}: {e}; choose another port (0: any free one)"
            ) from None
        self.port = self._server.port
        self._closed = False
        self._schemas: list = []
        self._channels: list = []
        self.skipped_topics: list[str] = []
        self.messages = 0
        self.time_ns = -1
        self._latest = -1
        self._next_time = 0
        self._waited = False
        self.waited_s = 0.0

    # -- information ----------------------------------------------------------------------------

    @property
    def url(self) -> str:
        """The WebSocket address to open in the viewer, e.g. ``ws://127.0.0.1:8765``."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    @property
    def clients(self) -> int:
        """Number of distinct clients that subscribed to a channel so far."""
        return len(self._listener.clients)

    def wait_for_client(self, timeout: float | None = None) -> bool:
        """Block until a client has subscribed to a channel, or ``timeout`` seconds passed.

        Parameters
        ----------
        timeout : float or None
            Seconds; None waits until a client subscribes.

        Returns
        -------
        bool
            True if a client subscribed (then ``settle`` seconds more were waited); False after
            the timeout or when a stop was requested (``cosim.master.request_stop``).
        """
        ev = self._listener.subscribed
        if not ev.is_set():
            deadline = None if timeout is None else time.monotonic() + timeout
            while not ev.is_set():
                left = 0.2 if deadline is None else min(0.2, deadline - time.monotonic())
                if left <= 0 or _stop_requested():
                    return False
                ev.wait(left)
            if self.settle > 0:
                time.sleep(self.settle)
        return True

    # -- mcap Writer interface -----------------------------------------------------------------

    def start(self, profile: str = "", library: str = "") -> None:
        """Begin a run: forget (and unadvertise) the channels of a previous one."""
        for ch in self._channels:
            if ch is not None:
                ch.close()
        self._schemas = []
        self._channels = []
        self.skipped_topics = []
        self.messages = 0
        self.time_ns = -1
        self._latest = -1
        self._next_time = 0
        self._waited = False
        self.waited_s = 0.0

    def add_metadata(self, name: str, data: dict) -> None:
        """Accepted and ignored: the protocol has no metadata records."""

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Remember a schema; returns its id (1, 2, ...) for :meth:`register_channel`."""
        self._schemas.append(self._fg.Schema(name=name, encoding=encoding, data=bytes(data)))
        return len(self._schemas)

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict | None = None) -> int:
        """Advertise ``topic`` on the server; returns the channel id for :meth:`add_message`.

        ``schema_id`` 0 means no schema: a JSON channel is then schemaless; another encoding
        without a schema cannot be advertised and its messages are dropped (``skipped_topics``).
        """
        schema = self._schemas[schema_id - 1] if schema_id else None
        if schema is None and message_encoding != "json":
            self.skipped_topics.append(topic)
            channel = None
        else:
            channel = self._fg.Channel(topic, schema=schema, message_encoding=message_encoding, context=self._context)
        self._channels.append(channel)
        return len(self._channels)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int = 0) -> None:
        """Publish one message with ``log_time`` (simulation time, integer ns) as its timestamp."""
        if not self._waited:
            self._waited = True
            if self.wait is None or self.wait > 0:
                t0 = time.perf_counter()
                self.wait_for_client(self.wait)
                self.waited_s += time.perf_counter() - t0  # not the run's: cosim run subtracts it
        channel = self._channels[channel_id - 1]
        if channel is None:
            return
        channel.log(data, log_time=log_time)
        self.messages += 1
        if log_time > self._latest:
            self._latest = log_time
            if log_time >= self._next_time:
                self._broadcast(log_time)

    def flush(self) -> None:
        """Broadcast the latest simulation time (the recorder flushes every simulated second)."""
        if self._latest >= 0:
            self._broadcast(self._latest)

    def finish(self) -> None:
        """End of the run: broadcast the final time; the server keeps serving until :meth:`close`."""
        self.flush()

    # -- beyond the Writer interface ------------------------------------------------------------

    def _broadcast(self, t_ns: int) -> None:
        if t_ns > self.time_ns:
            self._server.broadcast_time(t_ns)
            self.time_ns = t_ns
            self._next_time = t_ns + self.time_interval_ns

    def rewind(self) -> None:
        """Let time start over (a replay loop): the viewers are told to reset (new session)."""
        self.time_ns = -1
        self._latest = -1
        self._next_time = 0
        self._server.clear_session()

    def close(self, linger: float = 0.0) -> None:
        """Stop the server (idempotent).

        Parameters
        ----------
        linger : float
            Seconds to keep serving first while a client is still subscribed, so that the
            messages queued for it reach it (stopping the server drops them); it ends as soon as
            every client has unsubscribed or disconnected.
        """
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + linger
        while self._listener.active and time.monotonic() < deadline and not _stop_requested():
            time.sleep(0.05)
        for ch in self._channels:
            if ch is not None:
                ch.close()
        self._server.stop()

    def __enter__(self) -> LiveSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RealtimePacer(Observer):
    """Observer that keeps simulated time from running ahead of wall time.

    At every communication point at least ``interval`` of simulated time after the previous
    check (and at every ``advanced`` call) it sleeps until the wall clock has caught up with
    ``(t - t0) / speed``. When the run is more than ``tolerance`` behind, it cannot keep up:
    the deficit is added to :attr:`behind_s`, and pacing restarts from the current instant (the
    run does not race to recover lost time, which a viewer would see as fast forward).

    Parameters
    ----------
    speed : float
        Simulated seconds per wall second (1: real time).
    interval : float
        Simulated seconds between checks (pacing resolution; 0.02 s is about 50 frames/s).
    tolerance : float
        Wall seconds the run may lag before it counts as not keeping up.
    clock, sleep : callable, optional
        ``time.monotonic`` and ``time.sleep`` (replaceable in tests).

    Attributes
    ----------
    behind_s : float
        Total wall seconds by which the run fell behind (0 when it kept up).
    max_lag_s : float
        Largest lag seen at a check [s].
    late : int
        Number of times the run fell more than ``tolerance`` behind.
    """

    def __init__(
        self,
        speed: float = 1.0,
        *,
        interval: float = 0.02,
        tolerance: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed = {speed!r} must be a finite number > 0")
        if not (math.isfinite(interval) and interval > 0):
            raise ValueError(f"interval = {interval!r} s must be > 0")
        self.speed = float(speed)
        self.interval_ns = round(interval * NS)
        self.tolerance = float(tolerance)
        self._clock = clock
        self._sleep = sleep
        self._reset()

    def _reset(self) -> None:
        self.behind_s = 0.0
        self.max_lag_s = 0.0
        self.late = 0
        self.checks = 0
        self._wall0: float | None = None
        self._wall_start: float | None = None
        self._wall_end: float | None = None
        self._sim0 = 0
        self._t_first = 0
        self._t_last = 0
        self._next = 0

    def start(self, ex: Execution) -> None:
        self._reset()
        self._next = ex.start_ns

    def finish(self, ex: Execution, error: BaseException | None) -> None:
        self._wall_end = self._clock()

    def sample(self, ex: Execution, slot: Slot, t_ns: int) -> None:
        if t_ns >= self._next:
            self._pace(t_ns)

    def advanced(self, ex: Execution, t_ns: int) -> None:
        self._pace(t_ns)

    def _pace(self, t_ns: int) -> None:
        now = self._clock()
        self._next = t_ns + self.interval_ns
        if self._wall0 is None:  # the first communication point: initialization is behind us
            self._wall0 = self._wall_start = now
            self._sim0 = self._t_first = self._t_last = t_ns
            return
        self._t_last = max(self._t_last, t_ns)
        self.checks += 1
        ahead = self._wall0 + (t_ns - self._sim0) / NS / self.speed - now
        if ahead > 0:
            self._sleep(ahead)
            return
        lag = -ahead
        self.max_lag_s = max(self.max_lag_s, lag)
        if lag > self.tolerance:
            self.late += 1
            self.behind_s += lag
            self._wall0, self._sim0 = now, t_ns

    @property
    def kept_up(self) -> bool:
        """True if the run never fell more than ``tolerance`` behind."""
        return self.late == 0

    def report(self) -> dict:
        """What happened: ``speed``, ``kept_up``, ``behind_s``, ``max_lag_s``, ``late``, ``sim_s``, ``wall_s``."""
        end = self._wall_end if self._wall_end is not None else self._clock()
        wall = (end - self._wall_start) if self._wall_start is not None else 0.0
        return {
            "speed": self.speed,
            "kept_up": self.kept_up,
            "behind_s": self.behind_s,
            "max_lag_s": self.max_lag_s,
            "late": self.late,
            "sim_s": (self._t_last - self._t_first) / NS,
            "wall_s": wall,
        }

    def warning(self) -> str | None:
        """A sentence for the user when the run could not keep up, else None."""
        if self.kept_up:
            return None
        r = self.report()
        return (
            f"the run could not keep up with {'real time' if self.speed == 1 else f'{self.speed:g} x real time'}: "
            f"it fell behind {self.late} time(s), {r['behind_s']:.2f} s in total (largest lag {r['max_lag_s']:.2f} s); "
            f"{r['sim_s']:.2f} s simulated in {r['wall_s']:.2f} s"
        )


# ------------------------------------------------------------------------------------------------
# Replay
# ------------------------------------------------------------------------------------------------


@dataclass
class ReplayResult:
    """What :func:`replay` published.

    Attributes
    ----------
    messages : int
        Messages published (all passes).
    passes : int
        Times the file was played.
    log_s : float
        Time span of the log [s] (first to last ``log_time``).
    wall_s : float
        Wall time of the replay [s] (after the wait for a client).
    complete : bool
        The file was finished (has a summary); an unfinished one is read by streaming.
    topics : list of str
        Topics advertised.
    """

    messages: int
    passes: int
    log_s: float
    wall_s: float
    complete: bool
    topics: list[str]


def _open_log(path: Path):
    """(file, summary or None, channels {id: (Channel, Schema or None)}, start_ns, end_ns)."""
    from .logread import _check_magic, _count_streaming, _indexed_summary

    f = open(path, "rb")
    try:
        _check_magic(f, path)
        summary = _indexed_summary(f)
        if summary is not None:
            channels = {cid: (c, summary.schemas.get(c.schema_id)) for cid, c in summary.channels.items()}
            stats = summary.statistics
            start = stats.message_start_time if stats is not None and stats.message_count else None
            end = stats.message_end_time if stats is not None and stats.message_count else None
        else:
            by_topic, _, start, end = _count_streaming(f)
            channels = {c.id: (c, s) for c, s in by_topic.values()}
            f.seek(0)
    except BaseException:
        f.close()
        raise
    return f, summary, channels, start, end


def _messages(f, summary):
    """Messages of the file in file order (time order in cosim's logs), every intact chunk.

    A chunk that fails its CRC check or does not decompress is skipped, not the end of the pass
    (``cosim.logread._records``: through the chunk index of a finished file, else streaming).
    """
    from mcap.records import Message

    from .logread import _records

    f.seek(0)
    for record in _records(f):
        if isinstance(record, Message):
            yield record.channel_id, record


def replay(
    path: str | os.PathLike[str],
    sink: LiveSink,
    *,
    speed: float = 1.0,
    loop: bool = False,
    wait: float | None = 0.0,
    stop: threading.Event | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> ReplayResult:
    """Publish a recorded MCAP log through ``sink``, paced by the messages' ``log_time``.

    Every channel of the file is registered on the sink first (schemas, encodings and topics
    as recorded), then the messages are published in ``log_time`` order (finished file; an
    unfinished one, without summary, in file order by streaming, its complete chunks only),
    message ``m`` at wall time ``(m.log_time - t_first) / speed`` after the start. The sink
    broadcasts the log's time, so a viewer's clock follows the log.

    Parameters
    ----------
    path : path
        The MCAP file.
    sink : LiveSink
        The server to publish on (not closed here).
    speed : float
        Log seconds per wall second.
    loop : bool
        Start over at the end (viewers are told to reset) until ``stop`` is set or interrupted.
    wait : float or None
        Seconds to wait for a client to subscribe before publishing (0: do not wait; None:
        until one does).
    stop : threading.Event, optional
        Set it to end the replay after the current message; a stop request of the master
        (``cosim.master.request_stop``, which ``cosim`` sends on SIGINT and SIGTERM) does too.
    clock, sleep : callable, optional
        ``time.monotonic`` and ``time.sleep`` (replaceable in tests).

    Returns
    -------
    ReplayResult

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If ``path`` is not an MCAP file, or ``speed`` is not a finite number > 0.
    """
    if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
        raise ValueError(f"speed = {speed!r} must be a finite number > 0")
    path = Path(path)
    f, summary, channels, start_ns, end_ns = _open_log(path)
    messages = passes = 0
    wall = 0.0
    try:
        sink.start(profile="", library="quadcopter-cosim replay")
        ids: dict[int, int] = {}
        schema_ids: dict[int, int] = {}
        for cid, (channel, schema) in sorted(channels.items()):
            sid = 0
            if schema is not None:
                if schema.id not in schema_ids:
                    schema_ids[schema.id] = sink.register_schema(schema.name, schema.encoding, schema.data)
                sid = schema_ids[schema.id]
            ids[cid] = sink.register_channel(channel.topic, channel.message_encoding, sid)
        if wait is None or wait > 0:
            sink.wait_for_client(wait)
        sink._waited = True  # the wait above replaces the sink's own
        wall_start = clock()
        t_first = start_ns
        while True:
            passes += 1
            wall0 = clock()
            for cid, m in _messages(f, summary):
                if (stop is not None and stop.is_set()) or _stop_requested():
                    break
                sink_id = ids.get(cid)
                if sink_id is None:
                    continue
                if t_first is None:
                    t_first = m.log_time
                due = wall0 + (m.log_time - t_first) / NS / speed
                ahead = due - clock()
                while ahead > 0.001:  # in slices, so that a stop request is seen during long gaps
                    sleep(min(ahead, 0.1))
                    if (stop is not None and stop.is_set()) or _stop_requested():
                        break
                    ahead = due - clock()
                sink.add_message(sink_id, m.log_time, m.data, m.publish_time)
                messages += 1
            sink.flush()
            if not loop or (stop is not None and stop.is_set()) or _stop_requested() or messages == 0:
                break
            sink.rewind()
        sink.finish()
        wall = clock() - wall_start
    finally:
        f.close()
    span = (end_ns - start_ns) / NS if start_ns is not None and end_ns is not None else 0.0
    return ReplayResult(
        messages=messages,
        passes=passes,
        log_s=span,
        wall_s=wall,
        complete=summary is not None,
        topics=[c.topic for c, _ in channels.values()],
    )


# ------------------------------------------------------------------------------------------------
# Command line
# ------------------------------------------------------------------------------------------------


def _err(msg: str) -> None:
    from .cli import _err as err  # one place formats the command line's messages

    err(msg)


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number (0-65535; 0: any free port)") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} is out of range (0-65535; 0: any free port)")
    return port


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number of seconds >= 0")
    return value


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"speed {text!r} must be a finite number > 0 (1: real time)")
    return value


def _add_server_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--host",
        default=DEFAULT_HOST,
        metavar="HOST",
        help=f"address the WebSocket server listens on (default {DEFAULT_HOST}, this machine only)",
    )
    p.add_argument(
        "--port",
        type=_port,
        default=DEFAULT_PORT,
        metavar="PORT",
        help=f"its TCP port (default {DEFAULT_PORT}; 0: any free port, printed on stderr)",
    )


def add_run_options(run_parser: argparse.ArgumentParser) -> None:
    """Add ``--live``, ``--realtime``, ``--host``, ``--port``, ``--live-wait``, ``--live-linger`` to ``cosim run``.

    Parameters
    ----------
    run_parser : argparse.ArgumentParser
        The ``run`` sub-parser; :func:`live_sinks_and_observers` reads what these options set.
    """
    g = run_parser.add_argument_group("live view (Foxglove WebSocket, foxglove-sdk)")
    g.add_argument(
        "--live",
        action="store_true",
        help="also stream every channel to Foxglove / Lichtblick over WebSocket (simulation time)",
    )
    g.add_argument("--realtime", action="store_true", help="pace the run to wall time; reports when it cannot keep up")
    _add_server_options(g)
    g.add_argument(
        "--live-wait",
        type=_seconds,
        default=0.0,
        metavar="S",
        help="with --live: wait up to S seconds for a viewer to subscribe before the run's "
        "first message (default 0: do not wait)",
    )
    g.add_argument(
        "--live-linger",
        type=_seconds,
        default=1.0,
        metavar="S",
        help="with --live: keep serving up to S seconds after the run while a viewer is "
        "subscribed, so that it receives everything (default 1)",
    )


def live_sinks_and_observers(args: argparse.Namespace) -> tuple[list, list[Observer], Callable[[], dict | None]]:
    """What ``cosim run`` passes to ``run_scenario`` for ``--live`` and ``--realtime``.

    Starts the live server (and says so on stderr) when ``args.live`` is set.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``cosim run`` options (:func:`add_run_options`); missing options count as unset.

    Returns
    -------
    sinks : list
        For ``run_scenario(..., sinks=...)``: a :class:`LiveSink` with ``--live``, else empty.
    observers : list
        For ``run_scenario(..., extra_observers=...)``: a :class:`RealtimePacer` with
        ``--realtime``, else empty.
    close : callable
        Call it once after the run, also when it failed: it stops the server and returns the
        report for the summary (``{"url", "messages", "clients"}`` for the live view and
        ``"realtime"``: :meth:`RealtimePacer.report`), or None without either option. It
        warns on stderr when the run could not keep up with real time.

    Raises
    ------
    LiveError
        If the server cannot start (foxglove-sdk missing, address in use).
    """
    sinks: list = []
    observers: list[Observer] = []
    sink = None
    pacer = None
    if getattr(args, "live", False):
        sink = LiveSink(
            getattr(args, "host", DEFAULT_HOST),
            getattr(args, "port", DEFAULT_PORT),
            wait=getattr(args, "live_wait", 0.0),
        )
        waiting = f", waiting up to {args.live_wait:g} s for a viewer" if getattr(args, "live_wait", 0) else ""
        _err(f"live view on {sink.url}{waiting} (Foxglove / Lichtblick: Open connection > Foxglove WebSocket)")
        sinks.append(sink)
    if getattr(args, "realtime", False):
        pacer = RealtimePacer()
        observers.append(pacer)
    done: list[dict | None] = []

    def close() -> dict | None:
        if done:
            return done[0]
        report: dict = {}
        if sink is not None:
            sink.close(linger=getattr(args, "live_linger", 1.0))
            report.update(url=sink.url, messages=sink.messages, clients=sink.clients, waited_s=sink.waited_s)
        if pacer is not None:
            report["realtime"] = pacer.report()
            w = pacer.warning()
            if w:
                _err(f"warning: {w}")
        done.append(report or None)
        return done[0]

    return sinks, observers, close


def cmd_replay(args: argparse.Namespace) -> int:
    """``cosim replay FILE.mcap``: serve a log to Foxglove / Lichtblick; exit 0, or 2 on bad input."""
    path = Path(args.file)
    if not path.is_file():
        _err(f"no such file {path} (give the .mcap log of a run, e.g. logs/paper.mcap)")
        return EXIT_USAGE
    from .logread import _check_magic

    try:
        with open(path, "rb") as f:
            _check_magic(f, path)
    except ValueError as e:
        _err(f"{e}; give the .mcap log of a run")
        return EXIT_USAGE
    except OSError as e:
        _err(f"cannot read {path}: {e}")
        return EXIT_USAGE
    try:
        sink = LiveSink(args.host, args.port)
    except LiveError as e:
        _err(str(e))
        return EXIT_USAGE
    try:
        wait = args.wait
        until = "until a viewer subscribes" if wait is None else f"up to {wait:g} s for a viewer" if wait else ""
        _err(
            f"replaying {path} on {sink.url} at speed {args.speed:g}"
            + (f", waiting {until}" if until else "")
            + " (Foxglove / Lichtblick: Open connection > Foxglove WebSocket)"
        )
        result = replay(path, sink, speed=args.speed, loop=args.loop, wait=wait)
    except ValueError as e:
        _err(str(e))
        return EXIT_USAGE
    finally:
        sink.close(linger=args.linger)
    reason = _stop_requested()
    if reason:
        _err(f"replay stopped by {reason} after {result.messages} messages")
        return 143 if reason == "SIGTERM" else 130
    state = "" if result.complete else " (unfinished log: its complete chunks)"
    print(
        f"replayed {result.messages} messages{state}, {result.log_s:.3f} s of log in {result.wall_s:.2f} s "
        f"({result.passes} pass{'es' if result.passes != 1 else ''}, {sink.clients} client(s))"
    )
    return 0


def add_cli(subparsers) -> None:
    """Register ``cosim replay FILE.mcap [--speed X] [--host H] [--port P] [--loop] [--wait S] [--linger S]``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        What ``ArgumentParser.add_subparsers`` returned in ``cosim.cli.build_parser``.
    """
    p = subparsers.add_parser("replay", help="serve a recorded log to Foxglove / Lichtblick over WebSocket")
    p.add_argument("file", metavar="FILE.mcap", help="a log written by cosim run (finished or not)")
    p.add_argument("--speed", type=_speed, default=1.0, metavar="X", help="log seconds per wall second (default 1)")
    _add_server_options(p)
    p.add_argument("--loop", action="store_true", help="start over at the end (until Ctrl-C)")
    p.add_argument(
        "--wait",
        type=_seconds,
        default=None,
        metavar="S",
        help="wait up to S seconds for a viewer to subscribe before publishing "
        "(default: until one does; 0: start at once)",
    )
    p.add_argument(
        "--linger",
        type=_seconds,
        default=1.0,
        metavar="S",
        help="keep serving up to S seconds after the end while a viewer is subscribed (default 1)",
    )
    p.set_defaults(func=cmd_replay)


# ------------------------------------------------------------------------------------------------
# python -m cosim.live: the two commands without cosim.cli (until cli.py wires them)
# ------------------------------------------------------------------------------------------------
