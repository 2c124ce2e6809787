"""What a test needs from the machine: skipped where it is missing, but a failure under CI=true.

CI must not pass with a feature unverified because a compiler or a package was missing there.
"""

from __future__ import annotations

import os
import shutil

import pytest


def missing(what: str) -> None:
    """Skip the test for want of ``what``; under CI (CI=true) fail it instead."""
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"CI is missing {what}", pytrace=False)
    pytest.skip(f"missing {what}")


def require_compiler() -> str:
    """The C compiler (cc or gcc) that the FMI library and the C hosts are built with."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        missing("a C compiler (cc or gcc)")
    return cc
