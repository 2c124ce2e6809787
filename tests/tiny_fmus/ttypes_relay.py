"""Tiny test FMU ``TypesRelay`` (tests/test_types.py only): passes every FMI 2 type through.

Inputs ``r_in`` (Real), ``i_in`` (Integer), ``b_in`` (Boolean), ``s_in`` (String), ``mode_in``
(Enumeration Level). Outputs, each depending directly on its input (feedthrough)::

    r_out = r_in + 1    i_out = i_in + 1    b_out = not b_in    s_out = s_in + "!"
    mode_out = mode_in

and a state ``i_sum``: the sum of i_in over the steps taken (Integer, no feedthrough).
"""

import ttypes_xml
from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"


class TypesRelay(Fmi2Slave):
    author = "cosim tests"
    description = "Every FMI 2 type through (typed master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("r_in", 0.0, "input", description="a Real")
        self.declare("i_in", 0, "input", description="an Integer")
        self.declare("b_in", False, "input", description="a Boolean")
        self.declare("s_in", "", "input", description="a String")
        self.declare("mode_in", 1, "input", description="a Level")
        self.declare("r_out", 1.0, "output", description="r_in + 1", depends_on=["r_in"])
        self.declare("i_out", 1, "output", description="i_in + 1", depends_on=["i_in"])
        self.declare("b_out", True, "output", description="not b_in", depends_on=["b_in"])
        self.declare("s_out", "!", "output", description="s_in + '!'", depends_on=["s_in"])
        self.declare("mode_out", 1, "output", description="mode_in", depends_on=["mode_in"])
        self.declare("i_sum", 0, "output", description="sum of i_in over the steps taken", depends_on=[])

    def evaluate(self):
        self.r_out = self.r_in + 1.0
        self.i_out = self.i_in + 1
        self.b_out = not self.b_in
        self.s_out = self.s_in + "!"
        self.mode_out = self.mode_in

    def step(self, t, h):
        self.i_sum = self.i_sum + self.i_in
        return True

    def to_xml(self, model_options=None):
        return ttypes_xml.patch(
            super().to_xml(model_options),
            enumerations={"mode_in": "Level", "mode_out": "Level"},
            items={"Level": [("low", 1), ("mid", 2), ("high", 3)]},
        )
