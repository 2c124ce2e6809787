"""The paper's quadcopter model and control laws, with no FMI in them.

Modules, lowest first:

- :mod:`quadmodel.params`: airframe presets (validated frozen records, units, sources);
- :mod:`quadmodel.dynamics`: rotation (2), Euler-rate matrix (4), plant (5)-(6), mixer (10)-(11),
  its inverse (32), RK4;
- :mod:`quadmodel.gains`: LQR posture gains (22)-(28), attitude gain rules (30)-(31);
- :mod:`quadmodel.posture`: the outer loop (13), (16), (19), (26) and the attitude feedforward;
- :mod:`quadmodel.attitude`: the inner loop (29), (7), (32);
- :mod:`quadmodel.trajectory`: reference trajectories with analytic derivatives.

Every FMU bundles an identical copy of this package (docs/pitfalls.md, pythonfmu 4). Importing it costs
only the standard library; python-control is imported when posture gains are computed.
"""

__version__ = "0.1.0"
