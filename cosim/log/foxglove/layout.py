"""The topics a Foxglove / Lichtblick layout refers to (the shipped layout is checked against the log)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any


def _path_topic(path: str) -> str | None:
    """Topic of a Foxglove message path (``/topic.field``, ``"/quoted.topic".field``)."""
    path = path.strip()
    if not path:
        return None
    if path.startswith('"'):
        end = path.find('"', 1)
        return path[1:end] if end > 0 else None
    for i, ch in enumerate(path):
        if ch in ".[{":
            return path[:i] or None
    return path


def layout_topics(layout: Mapping[str, Any]) -> set[str]:
    """Every topic a Foxglove / Lichtblick layout references.

    Looks at each panel config in ``configById``: message paths (``paths[].value`` and
    ``xAxisPath.value`` of Plot panels, ``topicPath``), the ``topics`` mapping of 3D panels and
    ``topicToRender`` of Log panels. Numeric plot paths (reference lines) are ignored.

    Parameters
    ----------
    layout : mapping
        A layout as accepted by "Import layout from file".

    Returns
    -------
    set of str
        Topic names.
    """
    topics: set[str] = set()

    def add_path(value: Any) -> None:
        if not isinstance(value, str):
            return
        try:
            float(value)
            return  # reference line
        except ValueError:
            pass
        topic = _path_topic(value)
        if topic:
            topics.add(topic)

    for config in layout.get("configById", {}).values():
        if not isinstance(config, Mapping):
            continue
        for entry in config.get("paths", []) or []:
            if isinstance(entry, Mapping):
                add_path(entry.get("value"))
        x_axis = config.get("xAxisPath")
        if isinstance(x_axis, Mapping):
            add_path(x_axis.get("value"))
        add_path(config.get("topicPath"))
        panel_topics = config.get("topics")
        if isinstance(panel_topics, Mapping):
            topics.update(str(t) for t in panel_topics)
        render = config.get("topicToRender")
        if isinstance(render, str) and render:
            topics.add(render)
    return topics
