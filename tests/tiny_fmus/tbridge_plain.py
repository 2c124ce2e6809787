"""Tiny test FMU ``BridgePlain`` (tests/test_bridge.py only): a plain pythonfmu 0.7 slave.

It derives from pythonfmu's own Fmi2Slave (not the project's QuadSlave) and keeps no spare
references, so it is served by the FMI library's generic path, as any pythonfmu slave is:

- every type: Real ``x`` -> ``y = gain * x``, Integer ``n`` -> ``n_out = n + offset``, Boolean
  ``b`` -> ``b_out = not b``, String ``s`` -> ``s_out = s + suffix``;
- ``count`` (Integer output) counts the steps, ``t_out`` the time reached;
- ``gain`` must be finite and in [-100, 100]: otherwise exit_initialization_mode raises;
- ``fail_at`` > 0: do_step logs a warning and raises at that step number; ``reject_at`` > 0: do_step returns False
  there (fmi2Discard), with ``terminate_simulation`` set when ``reject_terminates`` is true;
- every step logs a debug message (status OK), and a warning when x < 0.
"""

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status


class BridgePlain(Fmi2Slave):
    author = "cosim tests"
    description = "Every FMI type, failures on request (FMI library tests)"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.gain = 2.0
        self.offset = 10
        self.suffix = "!"
        self.fail_at = 0
        self.reject_at = 0
        self.reject_terminates = False
        self.x = 1.0
        self.n = 1
        self.b = False
        self.s = "hello"
        self.y = 2.0
        self.n_out = 11
        self.b_out = True
        self.s_out = "hello!"
        self.count = 0
        self.t_out = 0.0
        self.terminate_simulation = False
        par = dict(causality=Fmi2Causality.parameter, variability=Fmi2Variability.tunable)
        self.register_variable(Real("gain", **par))
        self.register_variable(Integer("offset", **par))
        self.register_variable(String("suffix", **par))
        self.register_variable(Integer("fail_at", **par))
        self.register_variable(Integer("reject_at", **par))
        self.register_variable(Boolean("reject_terminates", **par))
        self.register_variable(Real("x", causality=Fmi2Causality.input))
        self.register_variable(Integer("n", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        self.register_variable(Boolean("b", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        self.register_variable(String("s", causality=Fmi2Causality.input, variability=Fmi2Variability.discrete))
        self.register_variable(Real("y", causality=Fmi2Causality.output))
        out = dict(causality=Fmi2Causality.output, variability=Fmi2Variability.discrete)
        self.register_variable(Integer("n_out", **out))
        self.register_variable(Boolean("b_out", **out))
        self.register_variable(String("s_out", **out))
        self.register_variable(Integer("count", **out))
        self.register_variable(Real("t_out", causality=Fmi2Causality.output))

    def exit_initialization_mode(self):
        if not (-100.0 <= self.gain <= 100.0):
            self.log(f"gain = {self.gain!r} must be in [-100, 100]", Fmi2Status.error)
            raise ValueError(f"gain = {self.gain!r} must be in [-100, 100]")
        self._outputs()

    def _outputs(self):
        self.y = self.gain * self.x
        self.n_out = self.n + self.offset
        self.b_out = not self.b
        self.s_out = self.s + self.suffix

    def do_step(self, current_time, step_size):
        self.count += 1
        if self.count == self.fail_at:
            self.log(f"step {self.count}: failing now", Fmi2Status.warning)
            raise RuntimeError(f"step {self.count} failed on request (fail_at)")
        if self.count == self.reject_at:
            self.terminate_simulation = bool(self.reject_terminates)
            return False
        self._outputs()
        self.t_out = current_time + step_size
        self.log(f"step {self.count} to t = {self.t_out:g} s")
        if self.x < 0:
            self.log(f"x = {self.x!r} is negative", Fmi2Status.warning)
        return True
