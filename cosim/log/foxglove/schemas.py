"""The JSON Schemas of the Foxglove messages the log carries, read from ``jsonschema/``.

Each file is an inlined version of the official schema (foxglove-sdk's ``schemas/jsonschema/``)
restricted to what Foxglove and Lichtblick accept for JSON channels: root ``"type": "object"``,
every object with ``properties``, every field typed, no ``$ref``, no unions (enumerations are
plain integers), no ``null``; the optional ``message_id`` and ``lineage`` fields of recent
versions are left out. tests/test_foxglove.py checks them against the SDK's own definitions.
"""

from __future__ import annotations

import json
from pathlib import Path

_FOLDER = Path(__file__).resolve().with_name("jsonschema")
_NAMES = ("foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.PosesInFrame", "foxglove.Log")

#: JSON Schemas by Foxglove schema name; register them under exactly these names with
#: ``encoding="jsonschema"`` so that the built-in panels recognise the topics.
SCHEMAS: dict[str, dict] = {name: json.loads((_FOLDER / f"{name}.json").read_text(encoding="utf-8")) for name in _NAMES}
