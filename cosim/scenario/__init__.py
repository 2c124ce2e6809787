"""Scenarios: TOML files, the built-ins, ``--set``, value rules, and resolving a scenario's system."""
