"""Tiny test FMU ``Mix`` (tests/test_master_loop.py only): three Real inputs, and the experiment it was given.

Inputs ``a``, ``b``, ``c``; output ``y = a + 10 b + 100 c`` depending on all three (direct
feedthrough); outputs ``t_start`` and ``t_stop``: the start and stop time of
``fmi2SetupExperiment`` (``t_stop`` -1 when the master defines none).
"""

from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"


class Mix(Fmi2Slave):
    author = "cosim tests"
    description = "Weighted sum of three inputs; reports its experiment (master tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("a", 0.0, "input", description="weight 1")
        self.declare("b", 0.0, "input", description="weight 10")
        self.declare("c", 0.0, "input", description="weight 100")
        self.declare("y", 0.0, "output", description="a + 10 b + 100 c", depends_on=["a", "b", "c"])
        self.declare("t_start", 0.0, "output", unit="s", description="start time of the experiment", depends_on=[])
        self.declare("t_stop", 0.0, "output", unit="s", description="stop time of the experiment", depends_on=[])

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        super().setup_experiment(start_time, stop_time, tolerance)
        self.t_start = float(start_time)
        self.t_stop = -1.0 if stop_time is None else float(stop_time)

    def evaluate(self):
        self.y = self.a + 10.0 * self.b + 100.0 * self.c
