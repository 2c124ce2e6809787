"""Tiny test FMU ``IntOnly`` (tests/test_types.py only): Integer variables and nothing else.

Parameter ``start``; output ``k = start + 3 n`` after n steps (no feedthrough).
"""

from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"


class IntOnly(Fmi2Slave):
    author = "cosim tests"
    description = "Only Integer variables (typed master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("start", 7, "parameter", description="first value of k")
        self.declare("k", 7, "output", description="start + 3 n", depends_on=[])
        self.count = 0

    def evaluate(self):
        self.k = self.start + 3 * self.count

    def step(self, t, h):
        self.count += 1
        self.evaluate()
        return True
