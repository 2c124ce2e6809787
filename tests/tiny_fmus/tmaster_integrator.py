"""Tiny test FMU ``Integrator`` (tests/test_master.py only): explicit Euler, y(t+h) = y(t) + h u(t).

Input ``u``, output ``y`` (starts at parameter ``y0``); ``y`` does not depend on ``u`` at the
same instant: no direct feedthrough.
"""

from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"


class Integrator(Fmi2Slave):
    author = "cosim tests"
    description = "Forward-Euler integrator (master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("y0", 0.0, "parameter", description="initial value of y")
        self.declare("u", 0.0, "input", description="rate of y")
        self.declare("y", 0.0, "output", description="integral of u", initial_depends_on=["y0"])
        self._stepped = False

    def prepare(self):
        if not self._stepped:
            self.y = self.y0
        return []

    def step(self, t, h):
        self.y = self.y + h * self.u
        self._stepped = True
        return True
