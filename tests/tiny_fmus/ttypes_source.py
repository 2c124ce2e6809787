"""Tiny test FMU ``TypesSource`` (tests/test_types.py only): one output of every FMI 2 type.

No inputs, no feedthrough. After n steps (n = 0 at initialization) its outputs are::

    r = gain * n           Real
    i = i0 + n             Integer
    b = flag xor (n odd)   Boolean
    s = label + str(n)     String
    mode = level           Enumeration Level (low = 1, mid = 2, high = 3)

Parameters: ``gain`` (Real, 0 to 10), ``i0`` (Integer, -5 to 100), ``flag`` (Boolean),
``label`` (String), ``level`` (Enumeration Level), ``stop_after`` (Integer: the step that
starts after that many steps returns False, which pythonfmu's binary reports as fmi2Discard
with fmi2Terminated true; 0: never).
"""

import ttypes_xml
from pythonfmu.enums import Fmi2Status
from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"

LEVELS = [("low", 1), ("mid", 2), ("high", 3)]


class TypesSource(Fmi2Slave):
    author = "cosim tests"
    description = "One output of every FMI 2 type (typed master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("gain", 0.5, "parameter", description="factor of r")
        self.declare("i0", 0, "parameter", description="first value of i")
        self.declare("flag", False, "parameter", description="b at n = 0")
        self.declare("label", "n", "parameter", description="prefix of s")
        self.declare("level", 2, "parameter", description="value of mode")
        self.declare("stop_after", 0, "parameter", description="ask to terminate after this many steps (0: never)")
        self.declare("r", 0.0, "output", description="gain * n", depends_on=[])
        self.declare("i", 0, "output", description="i0 + n", depends_on=[])
        self.declare("b", False, "output", description="flag xor (n odd)", depends_on=[])
        self.declare("s", "n0", "output", description="label + n", depends_on=[])
        self.declare("mode", 2, "output", description="level", depends_on=[])
        self.count = 0

    def evaluate(self):
        n = self.count
        self.r = self.gain * n
        self.i = self.i0 + n
        self.b = bool(self.flag) != (n % 2 == 1)
        self.s = f"{self.label}{n}"
        self.mode = self.level

    def step(self, t, h):
        if self.stop_after and self.count >= self.stop_after:
            self.log(
                f"TypesSource: done after {self.count} steps, asking to terminate at t = {t:.4f} s",
                Fmi2Status.warning,  # a warning: the host logs it without loggingOn
            )
            self.terminate_simulation = True  # what fmi2GetBooleanStatus(fmi2Terminated) answers
            return False
        self.count += 1
        self.evaluate()
        return True

    def to_xml(self, model_options=None):
        return ttypes_xml.patch(
            super().to_xml(model_options),
            bounds={"gain": (0.0, 10.0), "i0": (-5, 100)},
            enumerations={"level": "Level", "mode": "Level"},
            items={"Level": LEVELS},
        )
