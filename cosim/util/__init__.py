"""Helpers below everything else: optional dependencies, the process's temporary folder."""
