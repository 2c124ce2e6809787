"""A channel's JSON messages as arrays: :class:`Series`, and the decoding of batches of flat JSON
objects of numbers into float64 columns (the channel's JSON Schema says which fields are strings).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from mcap.records import Schema

if TYPE_CHECKING:  # numpy is imported where the series are built: cosim info reads none
    import numpy as np


#: Messages decoded per ``json.loads`` call; bounds the memory taken by decoded dicts.
_DECODE_BATCH = 20_000


@dataclass(frozen=True, eq=False)
class Series:
    """The messages of one channel as arrays, one element per message.

    Parameters
    ----------
    t : numpy.ndarray
        Simulation time of each message in seconds (float64), from its ``log_time`` in
        nanoseconds divided by 1e9, in ascending order.
    fields : dict of str to numpy.ndarray
        One float64 array per JSON field, each of the same length as `t`. A field missing from
        some messages is NaN there. Booleans are 1.0 and 0.0; fields the channel's schema types
        ``string`` are not numbers and are left out (their names are in ``strings``).

    Examples
    --------
    >>> s = Series(np.array([0.0, 0.01]), {"x": np.array([1.0, 2.0])})
    >>> s["x"]
    array([1., 2.])
    >>> len(s), "x" in s
    (2, True)
    """

    t: np.ndarray
    fields: dict[str, np.ndarray]
    strings: tuple[str, ...] = ()

    def __getitem__(self, name: str) -> np.ndarray:
        """Return the array of field `name`; raise KeyError naming the known fields if absent."""
        try:
            return self.fields[name]
        except KeyError:
            known = ", ".join(self.fields) or "none"
            raise KeyError(f"no field {name!r} in this series (fields: {known})") from None

    def __contains__(self, name: object) -> bool:
        return name in self.fields

    def __len__(self) -> int:
        return len(self.t)


def _decode_or_note(topic, datas, wanted, strings, errors: dict[str, str] | None) -> dict[str, np.ndarray] | None:
    try:
        return _decode(topic, datas, wanted, strings)
    except ValueError as e:
        if errors is None:
            raise
        errors[topic] = str(e)
        return None


def _decode(
    topic: str, datas: list[bytes], wanted: list[str] | None, strings: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """One batch of JSON messages as float64 columns (the wanted fields, or every numeric one)."""
    import numpy as np
    import orjson

    joined = b"[" + b",".join(datas) + b"]"
    try:
        decoded = orjson.loads(joined)
    except orjson.JSONDecodeError:
        try:
            decoded = json.loads(joined)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"topic {topic!r}: a message is not valid JSON ({exc})") from None
    del joined
    for m in decoded:
        if type(m) is not dict:
            raise ValueError(f"topic {topic!r}: a message is not a JSON object")
    if wanted is None:
        names = decoded[0].keys()
        if not all(m.keys() == names for m in decoded):
            names = dict.fromkeys(k for m in decoded for k in m)
        wanted = [n for n in names if n not in strings]
    if len(wanted) > 1:  # every field in every message, all numbers: one array for the batch
        import operator

        pick = operator.itemgetter(*wanted)
        try:
            table = np.array([pick(m) for m in decoded])
        except (KeyError, ValueError, TypeError):
            table = None
        if table is not None and table.ndim == 2 and table.dtype.kind in "biuf":
            table = table.astype(np.float64, copy=False)
            return {name: table[:, j] for j, name in enumerate(wanted)}
    nan = float("nan")
    out = {}
    for name in wanted:  # a field missing somewhere (NaN there), or not a number: field by field
        arr = np.asarray([m.get(name, nan) for m in decoded])
        if arr.ndim != 1 or arr.dtype.kind not in "biuf":
            raise ValueError(
                f"topic {topic!r}: field {name!r} is not a number in every message "
                "(expected a flat JSON object of numbers)"
            )
        out[name] = arr.astype(np.float64, copy=False)
    return out


def schema_field_types(schema: Schema | None) -> dict[str, str] | None:
    """``{field: JSON type}`` of a JSON Schema's properties; None when not a JSON Schema object."""
    if schema is None or schema.encoding != "jsonschema":
        return None
    try:
        props = json.loads(schema.data).get("properties")
    except (ValueError, AttributeError, RecursionError):  # RecursionError: a hostile schema's nesting
        return None
    if not isinstance(props, dict):
        return None
    return {k: (v.get("type") if isinstance(v, dict) else None) for k, v in props.items()}


def _to_series(topic: str, times: list[int], chunks: list[bytes], schema: Schema | None) -> Series:
    """Decode one topic's raw JSON messages into a Series; ValueError naming `topic` if not flat."""
    import numpy as np

    n = len(chunks)
    if n == 0:
        return _frozen(np.empty(0), {k: np.empty(0) for k in _schema_fields(schema)})

    types = schema_field_types(schema) or {}
    strings = tuple(k for k, v in types.items() if v == "string")
    parts: dict[str, list[np.ndarray]] = {}
    done = 0  # messages decoded so far
    for start in range(0, n, _DECODE_BATCH):
        try:
            decoded = json.loads(b"[" + b",".join(chunks[start : start + _DECODE_BATCH]) + b"]")
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"topic {topic!r}: a message is not valid JSON ({exc})") from None
        if strings:
            for m in decoded:
                if type(m) is dict:
                    for k in strings:
                        m.pop(k, None)
        batch = dict(_batch_columns(topic, decoded))
        for name in batch:
            if name not in parts:  # first seen in this batch: NaN in the earlier ones
                parts[name] = [np.full(done, np.nan)]
        for name, column in parts.items():
            column.append(batch[name] if name in batch else np.full(len(decoded), np.nan))
        done += len(decoded)
        del decoded, batch

    fields = {name: np.concatenate(p) for name, p in parts.items()}
    t_ns = np.asarray(times, dtype=np.int64)
    if n > 1 and np.any(t_ns[1:] < t_ns[:-1]):
        order = np.argsort(t_ns, kind="stable")
        t_ns = t_ns[order]
        fields = {k: v[order] for k, v in fields.items()}
    return _frozen(t_ns / 1e9, fields, strings)


def _batch_columns(topic: str, decoded: list[Any]) -> Iterator[tuple[str, np.ndarray]]:
    """Yield (field, float64 array) for one decoded batch; ValueError if not flat numbers."""
    import numpy as np

    for m in decoded:
        if type(m) is not dict:
            raise ValueError(f"topic {topic!r}: a message is not a JSON object")
    keys = decoded[0].keys()
    if all(m.keys() == keys for m in decoded):
        columns = ((name, [m[name] for m in decoded]) for name in list(keys))
    else:
        nan = float("nan")
        names = dict.fromkeys(k for m in decoded for k in m)
        columns = ((name, [m.get(name, nan) for m in decoded]) for name in names)
    for name, values in columns:
        arr = np.asarray(values)
        # numpy infers the type: numbers give b/i/u/f; strings, null, lists, objects do not.
        if arr.ndim != 1 or arr.dtype.kind not in "biuf":
            raise ValueError(
                f"topic {topic!r}: field {name!r} is not a number in every message "
                "(expected a flat JSON object of numbers)"
            )
        yield name, arr.astype(np.float64, copy=False)


def _schema_fields(schema: Schema | None) -> list[str]:
    """Numeric property names of a JSON schema, [] when unknown."""
    if schema is None or schema.encoding != "jsonschema":
        return []
    try:
        props = json.loads(schema.data).get("properties", {})
    except (ValueError, AttributeError, RecursionError):
        return []
    return [k for k, v in props.items() if isinstance(v, dict) and v.get("type") in ("number", "integer", "boolean")]


def _frozen(t: np.ndarray, fields: dict[str, np.ndarray], strings: tuple[str, ...] = ()) -> Series:
    import numpy as np

    t = np.ascontiguousarray(t, dtype=np.float64)
    t.flags.writeable = False
    for arr in fields.values():
        arr.flags.writeable = False
    return Series(t=t, fields=fields, strings=strings)
