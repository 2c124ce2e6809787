"""The unit of the project's clock: time is an integer count of nanoseconds (docs/design.md)."""

#: Nanoseconds per second.
NS = 1_000_000_000
