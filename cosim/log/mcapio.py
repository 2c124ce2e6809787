"""Copy the intact part of an MCAP log into a finished one: :func:`copy_intact`, which both
``cosim recover`` (:func:`cosim.log.reader.recover`) and the recorder's salvage of a log whose
writer process died (:func:`cosim.log.writer.salvage`) use.

What is kept: the header (profile and library), every metadata record (the run's ``cosim``
record: scenario, parameters, coupling), every schema, every channel with its metadata, and
every message of every intact chunk, in file order. What is skipped: a chunk that fails its CRC
or does not decompress, bytes that hold no intact record (the reader resynchronizes at the next
intact chunk), a chunk that repeats one before it, and the tail a crash cut short; the
``damage`` list says what was skipped (:class:`cosim.log.reader.Damage`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import IO, Any

from mcap.records import Channel, Header, Message, Metadata, Schema

from cosim.log.mcapwrite import chunk_writer
from cosim.log.records import Damage, _check_magic, _scan, skipped_summary
from cosim.log.summary import summary_info

#: The chunk size of a copy: mcap's own default (1 MiB), which the copies were always written with.
MCAP_CHUNK_SIZE = 1024 * 1024

#: The library written into a copy whose source has no intact header.
LIBRARY = "quadcopter-cosim"


@dataclass
class Copied:
    """What :func:`copy_intact` wrote."""

    messages: int = 0  #: messages copied (the note, if any, not counted)
    metadata: int = 0  #: metadata records copied
    last_time: int = 0  #: the largest log time copied [ns]
    log_channel: int | None = None  #: the copy's id of the ``/log`` channel, if there is one


def copy_intact(src: IO[bytes], out: IO[bytes], *, damage=None, note=None) -> Copied:
    """Write a finished, indexed, zstd-compressed copy of what ``src`` holds intact into ``out``.

    Parameters
    ----------
    src : binary file
        The MCAP file to read (finished, unfinished or damaged), from its start.
    out : binary file
        Where the copy goes (written and finished, not closed).
    damage : cosim.log.reader.Damage, optional
        Filled with what was skipped.
    note : (log_time [ns], level, name, text), optional
        A ``foxglove.Log`` message appended on the copy's ``/log`` channel, at no earlier time
        than the last copied message (the salvage says why the log was copied).
    """
    w = chunk_writer(out, chunk_size=MCAP_CHUNK_SIZE)  # the log's own zstd level
    started = False
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    done = Copied()

    def start(profile: str = "", library: str = LIBRARY) -> None:
        nonlocal started
        if not started:
            w.start(profile=profile, library=library)
            started = True

    for r in _scan(src, damage):
        if isinstance(r, Header):
            start(r.profile, r.library)
            continue
        start()
        if isinstance(r, Metadata):
            w.add_metadata(r.name, r.metadata)
            done.metadata += 1
        elif isinstance(r, Schema):
            if r.id not in schemas:
                schemas[r.id] = w.register_schema(r.name, r.encoding, r.data)
        elif isinstance(r, Channel):
            if r.id not in channels:
                channels[r.id] = w.register_channel(
                    r.topic, r.message_encoding, schemas.get(r.schema_id, 0), r.metadata
                )
                if r.topic == "/log":
                    done.log_channel = channels[r.id]
        elif isinstance(r, Message) and r.channel_id in channels:
            w.add_message(channels[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
            done.messages += 1
            done.last_time = max(done.last_time, r.log_time)
    start()
    if note is not None and done.log_channel is not None:
        from cosim.log import foxglove

        t, level, name, text = note
        t = max(t, done.last_time)
        w.add_message(done.log_channel, t, foxglove.dumps(foxglove.log_message(t, level, name, text)), t)
    w.finish()
    return done


class NothingToRecover(ValueError):
    """An MCAP file without a single intact message (``cosim recover`` exits 2)."""


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> dict[str, Any]:
    """Write an indexed, finished copy of a (possibly unfinished or damaged) MCAP file.

    What :func:`copy_intact` keeps (the header, the run's metadata, schemas, channels with their
    metadata, the messages of every intact chunk) is written to ``dst`` with zstd chunks, indexes
    and a summary; what it skips is listed. The source is
    checked before the destination is touched; the copy is written to ``dst.partial`` under a
    lock and renamed onto ``dst`` when finished (:mod:`cosim.log.files`), so a failed recovery
    never truncates anything. Returns ``summary_info(dst)`` with ``skipped``, the list of the
    damaged chunks left out.

    Raises
    ------
    NothingToRecover
        If ``src`` holds no intact message (nothing is written).
    ValueError
        If ``src`` is not an MCAP file, or ``dst`` (or its temporary file) is ``src`` itself,
        also through a symbolic or hard link.
    FileNotFoundError
        If ``src`` does not exist.
    cosim.log.files.CannotWrite
        If ``dst`` cannot be written (the source is untouched, ``dst`` too).
    """
    from cosim.log import files as logfile

    dst = os.fspath(dst)
    with open(src, "rb") as f:
        if not os.path.isfile(src):
            raise ValueError(f"{os.fspath(src)}: not a regular file")
        _check_magic(f, src)
        for target in (dst, os.fspath(logfile.partial_path(dst))):
            if os.path.abspath(src) == os.path.abspath(target) or (
                os.path.exists(target) and os.path.samefile(src, target)
            ):
                raise ValueError(
                    f"{dst}: the recovered copy must not overwrite the original "
                    f"({target} is {os.fspath(src)}, also through a link)"
                )
        claim = logfile.claim(dst)
        damage = Damage()
        try:
            claim.written = True
            try:
                copied = copy_intact(f, claim.file, damage=damage).messages
            except OSError as e:
                raise logfile.CannotWrite(dst, logfile.reason(e), e.errno) from None
            if copied == 0:
                raise NothingToRecover(
                    f"{os.fspath(src)}: no intact message to recover"
                    + (f" ({skipped_summary(damage)})" if skipped_summary(damage) else "")
                )
            claim.commit()
        finally:
            if not claim.committed:
                claim.written = False  # nothing worth keeping: the partial copy is removed
            claim.release()
    info = summary_info(dst)
    info["skipped"] = damage
    info["skipped_bytes"] = damage.skipped_bytes
    info["duplicates"] = damage.duplicates
    info["moved_aside"] = claim.moved_aside
    return info
