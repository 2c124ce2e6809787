"""The mcap ``Writer`` interface fanned out to several writers: the log's file and the sinks of
a live view (:class:`_Tee`).
"""

from __future__ import annotations


class _Tee:
    """The mcap Writer's interface, fanned out to the file's writer and to other sinks.

    A sink is any object with mcap's ``Writer`` methods ``start``, ``add_metadata``,
    ``register_schema``, ``register_channel``, ``add_message``, ``flush`` and ``finish`` (the live
    WebSocket server implements them). Ids handed out are the tee's own; each sink keeps its own.
    """

    def __init__(self, writers: list):
        self.writers = writers
        self._schemas: list[list[int]] = []
        self._channels: list[list[int]] = []

    def start(self, profile: str = "", library: str = "") -> None:
        for w in self.writers:
            w.start(profile=profile, library=library)

    def add_metadata(self, name: str, data: dict) -> None:
        for w in self.writers:
            w.add_metadata(name, data)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas.append([w.register_schema(name=name, encoding=encoding, data=data) for w in self.writers])
        return len(self._schemas)

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        ids = self._schemas[schema_id - 1]
        self._channels.append(
            [
                w.register_channel(topic=topic, message_encoding=message_encoding, schema_id=i)
                for w, i in zip(self.writers, ids)
            ]
        )
        return len(self._channels)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        for w, i in zip(self.writers, self._channels[channel_id - 1]):
            w.add_message(i, log_time, data, publish_time)

    def flush(self) -> None:
        for w in self.writers:
            w.flush()

    def finish(self) -> None:
        errors = []
        for w in self.writers:
            try:
                w.finish()
            except Exception as e:  # finish every sink, then report
                errors.append(e)
        if errors:
            raise errors[0]
