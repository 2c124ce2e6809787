"""Replay: a recorded MCAP log (finished or not) published through a :class:`~cosim.live.server.LiveSink`."""

from __future__ import annotations

import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from cosim.core.master import NS

from .server import LiveSink, stop_requested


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
    skipped : str
        What the first pass passed over (damaged chunks, bytes, duplicated chunks), or ``""``.
    """

    messages: int
    passes: int
    log_s: float
    wall_s: float
    complete: bool
    topics: list[str]
    skipped: str = ""


def _open_log(path: Path):
    """(file, summary or None, channels {id: (Channel, Schema or None)}, start_ns, end_ns)."""
    from cosim.log.index import _indexed_summary
    from cosim.log.records import _check_magic
    from cosim.log.summary import _count_streaming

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


def _messages(f, summary, damage=None):
    """Messages of the file in file order (time order in cosim's logs), every intact chunk.

    A chunk that fails its CRC check or does not decompress is skipped, not the end of the pass
    (``cosim.log.index._records``: through the chunk index of a finished file, else streaming),
    and described in ``damage`` if given.
    """
    from mcap.records import Message

    from cosim.log.index import _records

    f.seek(0)
    for record in _records(f, damage):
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
        (``cosim.core.master.request_stop``, which ``cosim`` sends on SIGINT and SIGTERM) does too.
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
        from cosim.log.reader import Damage, skipped_summary

        damage = Damage()
        while True:
            passes += 1
            wall0 = clock()
            for cid, m in _messages(f, summary, damage if passes == 1 else None):
                if (stop is not None and stop.is_set()) or stop_requested():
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
                    if (stop is not None and stop.is_set()) or stop_requested():
                        break
                    ahead = due - clock()
                sink.add_message(sink_id, m.log_time, m.data, m.publish_time)
                messages += 1
            sink.flush()
            if not loop or (stop is not None and stop.is_set()) or stop_requested() or messages == 0:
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
        skipped=skipped_summary(damage),
    )
