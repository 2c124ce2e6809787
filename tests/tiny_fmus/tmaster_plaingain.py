"""Tiny test FMU ``PlainGain`` (tests/test_master.py only): y = k u on plain pythonfmu.

Derives from pythonfmu's own Fmi2Slave and declares no output dependencies (pythonfmu writes
``<Outputs><Unknown index=.../>`` without a ``dependencies`` attribute), so by FMI 2.0's default
``y`` depends on every input: the master must treat it as direct feedthrough.
"""

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real

# pythonfmu 0.7's binary takes one reference from this module's globals at every instantiation
# (see quadfmu.QuadSlave.__init_subclass__, which does this properly for the project's slaves);
# a plain pythonfmu slave needs spare references to survive the tests' instantiations.
_SPARE_REFERENCES = [globals()] * 1000


class PlainGain(Fmi2Slave):
    author = "cosim tests"
    description = "Static gain y = k u without declared dependencies (master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.k = 1.0
        self.u = 0.0
        self.register_variable(Real("k", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed))
        self.register_variable(Real("u", causality=Fmi2Causality.input, variability=Fmi2Variability.continuous))
        self.register_variable(
            Real(
                "y",
                causality=Fmi2Causality.output,
                variability=Fmi2Variability.continuous,
                getter=lambda: self.k * self.u,
            )
        )

    def do_step(self, current_time, step_size):
        return True
