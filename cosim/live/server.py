"""The live view's server: a foxglove-sdk WebSocket server behind mcap's ``Writer`` interface.

The recorder fans every message out to a :class:`LiveSink` as to its file; the package's
docstring (:mod:`cosim.live`) says what a viewer sees and how waiting and lingering work.
"""

from __future__ import annotations

import math
import sys
import threading
import time

#: Loopback only, unless the user asks for another address.
DEFAULT_HOST = "127.0.0.1"
#: The port Foxglove and Lichtblick propose for a Foxglove WebSocket connection.
DEFAULT_PORT = 8765
#: WebSocket subprotocol the foxglove-sdk server accepts (``foxglove.websocket.v1`` is refused).
SUBPROTOCOL = "foxglove.sdk.v1"


class LiveError(RuntimeError):
    """The live server cannot be started (foxglove-sdk missing, address in use or invalid)."""


def stop_requested() -> str | None:
    """The reason of a pending stop request (``cosim.core.master.request_stop``: SIGINT, SIGTERM)."""
    # the master's hooks are looked up, not imported: a process that never loaded them has no
    # stop request in it (and the command line's help and options stay free of numpy)
    hooks = sys.modules.get("cosim.core.hooks")
    return hooks.pending_stop() if hooks is not None else None


def _sdk():
    """The foxglove module and its ``Capability`` enum, or MissingExtra naming the 'live' extra."""
    try:
        import foxglove
        from foxglove.websocket import Capability, ServerListener
    except ImportError as e:  # pragma: no cover - depends on the environment
        from cosim.util.extras import MissingExtra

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


def _bind_hint(host: str, error: Exception) -> str:
    """What to change when the server cannot listen: the host when it names no address of this
    machine (a name that does not resolve, an address of another machine), else the port."""
    import socket

    choices = "127.0.0.1: this machine only, 0.0.0.0: every interface"
    try:
        socket.getaddrinfo(host, None)
    except (OSError, UnicodeError, ValueError):
        return f"{host!r} is no host name or address; give one of this machine's ({choices})"
    if "os error 99" in str(error) or "Cannot assign requested address" in str(error):
        return f"{host} is no address of this machine; give one of its own ({choices})"
    return "choose another port (0: any free one)"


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
        from cosim.core.master import NS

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
            raise LiveError(f"cannot serve the live view on {host}:{port}: {e}; {_bind_hint(host, e)}") from None
        self.port = self._server.port
        self._closed = False
        self._schemas: list = []
        self._reset_run()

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
            the timeout or when a stop was requested (``cosim.core.master.request_stop``).

        foxglove-sdk calls ``on_subscribe`` before it attaches the client to the channel
        (foxglove-sdk pull request 533): a message logged in between is dropped. So after the
        callback this also waits (within ``timeout``) until a subscribed channel has a sink; on a
        loaded machine that took seconds, and the viewer of a short run received nothing.
        """
        ev = self._listener.subscribed
        if not ev.is_set():
            deadline = None if timeout is None else time.monotonic() + timeout
            while not ev.is_set():
                left = 0.2 if deadline is None else min(0.2, deadline - time.monotonic())
                if left <= 0 or stop_requested():
                    return False
                ev.wait(left)
            while not self._subscription_attached():
                if (deadline is not None and time.monotonic() >= deadline) or stop_requested():
                    break
                time.sleep(0.01)
            if self.settle > 0:
                time.sleep(self.settle)
        return True

    def _subscription_attached(self) -> bool:
        """Whether a channel some client subscribed to has that client's sink attached."""
        subscribed = {channel_id for _, channel_id in set(self._listener.active)}
        channels = [ch for ch in self._channels if ch is not None and ch.id() in subscribed]
        return not channels or any(ch.has_sinks() for ch in channels)

    # -- mcap Writer interface -----------------------------------------------------------------

    def start(self, profile: str = "", library: str = "") -> None:
        """Begin a run: forget (and unadvertise) the channels of a previous one."""
        for ch in self._channels:
            if ch is not None:
                ch.close()
        self._schemas = []
        self._reset_run()

    def _reset_run(self) -> None:
        """The state of one run: no channels, no message, no time broadcast, no wait yet."""
        self._channels = []
        self.skipped_topics: list[str] = []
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
        while self._listener.active and time.monotonic() < deadline and not stop_requested():
            time.sleep(0.05)
        for ch in self._channels:
            if ch is not None:
                ch.close()
        self._server.stop()

    def __enter__(self) -> LiveSink:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
