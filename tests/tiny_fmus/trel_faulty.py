"""Tiny test FMU ``Faulty`` (tests/test_reliability.py only): misbehaves on purpose at ``fault_time``.

``mode``: ``none`` (behaves), ``raise`` (a Python exception in do_step: fmi2Error), ``discard``
(do_step returns False: fmi2Discard), ``nan`` (its output becomes NaN), ``sleep`` (do_step
blocks for ``sleep`` seconds of wall time, for interruption tests), ``exit`` (the process ends at
once with ``os._exit(7)``: no clean-up of any kind, as a crash). Output ``y`` is its time.
"""

import math
import os
import time

from pythonfmu.enums import Fmi2Status
from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"


class Faulty(Fmi2Slave):
    author = "cosim tests"
    description = "Fails on purpose (reliability tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("mode", "none", "parameter", description="none, raise, discard, nan, sleep or exit")
        self.declare("fault_time", 0.05, "parameter", unit="s", description="when to misbehave")
        self.declare("sleep", 60.0, "parameter", unit="s", description="how long to block in sleep mode")
        self.declare("u", 0.0, "input", description="an input (connected to a counter)")
        self.declare("y", 0.0, "output", unit="s", description="the FMU's time", depends_on=[])

    def step(self, t, h):
        if t + 1e-12 >= self.fault_time:
            if self.mode == "raise":
                self.log(
                    f"deliberate fault at t = {t:.4f} s",
                )
                raise RuntimeError(f"deliberate fault at t = {t:.4f} s")
            if self.mode == "discard":
                self.log(f"deliberate discard at t = {t:.4f} s", Fmi2Status.warning)  # why: a warning
                return False
            if self.mode == "nan":
                self.y = math.nan
                return True
            if self.mode == "sleep":
                time.sleep(self.sleep)
            if self.mode == "exit":
                os._exit(7)
        self.y = t + h
        return True
