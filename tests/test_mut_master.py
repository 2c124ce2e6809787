"""The master's public API checked value by value (tests/MUTANTS.md)."""

from __future__ import annotations
