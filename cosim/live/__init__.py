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

Command line (:mod:`cosim.commands.run` and :mod:`cosim.commands.replay`)::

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

The foxglove-sdk package is imported only when a server is started (:class:`LiveError` names
it when missing). Library code here never prints.

Modules: :mod:`~cosim.live.server` (the WebSocket server as an mcap writer),
:mod:`~cosim.live.pacing` (real time), :mod:`~cosim.live.replay` (a log served again).
"""

import importlib

#: Where each name of the package lives: imported on first use (PEP 562), so that the command
#: line's options (the server's defaults) do not load the master and numpy.
_HOMES = {
    "RealtimePacer": "pacing",
    "ReplayResult": "replay",
    "replay": "replay",
    "DEFAULT_HOST": "server",
    "DEFAULT_PORT": "server",
    "SUBPROTOCOL": "server",
    "LiveError": "server",
    "LiveSink": "server",
}


def __getattr__(name: str):
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{home}"), name)
    globals()[name] = value
    return value


__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "SUBPROTOCOL",
    "LiveError",
    "LiveSink",
    "RealtimePacer",
    "ReplayResult",
    "replay",
]
