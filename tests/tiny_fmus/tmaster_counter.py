"""Tiny test FMU ``Counter`` (tests/test_master.py only): counts its own steps.

No inputs. Outputs ``n`` (steps taken so far) and ``t`` (its internal time, the end of its last
step). Neither depends on an input: no direct feedthrough.
"""

from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"


class Counter(Fmi2Slave):
    author = "cosim tests"
    description = "Counts its steps (master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("n", 0.0, "output", description="number of steps taken so far")
        self.declare("t", 0.0, "output", unit="s", description="internal time (end of the last step)")

    def step(self, t, h):
        self.n = self.n + 1.0
        self.t = t + h
        return True
