"""Tiny test FMU ``Gain`` (tests/test_master.py only): y = k u, direct feedthrough.

Input ``u``, parameter ``k``, output ``y`` declared as depending on ``u`` (ModelStructure).
"""

from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"


class Gain(Fmi2Slave):
    author = "cosim tests"
    description = "Static gain y = k u (master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("k", 1.0, "parameter", description="gain")
        self.declare("u", 0.0, "input", description="input")
        self.declare("y", 0.0, "output", description="k u", depends_on=["u"])

    def evaluate(self):
        self.y = self.k * self.u
