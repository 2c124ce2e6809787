"""One instance in an execution with its value buffers (:class:`Slot`), and the ports of its
other FMI types (:class:`Port`). Observers read them; only the master writes them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cosim.core.fmi import Batch, FmuInstance


@dataclass
class Port:
    """The inputs or outputs of one instance of one FMI type other than Real (read-only for observers).

    ``values`` holds the current values: int32 for Integer (Enumerations included) and Boolean
    (0 or 1, as fmi2Boolean), Python ``str`` objects for String. For outputs it is a view on the
    execution's bus of that type; for numeric inputs a view on the batch's ctypes array.
    """

    type: str
    names: list[str]
    values: np.ndarray
    batch: Batch
    gather: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # inputs: bus index
    groups: list[tuple[int, np.ndarray, np.ndarray]] = field(default_factory=list)  # Jacobi: (lcm, dst, src)


@dataclass
class Slot:
    """One instance in the execution with its buffers (read-only for observers).

    ``inputs``/``outputs`` (and ``input_names``/``output_names``) are the Real ones, float64;
    the other FMI types are in ``other_inputs``/``other_outputs``, one :class:`Port` per type
    present (Integer, Boolean, String, in that order). :meth:`signals` lists them all.
    """

    index: int
    name: str
    instance: FmuInstance
    step_ns: int
    decimation: int
    feedthrough: bool
    input_names: list[str]
    output_names: list[str]
    inputs: np.ndarray  # current input values (view on the input batch)
    outputs: np.ndarray  # current output values (view on the execution's bus)
    in_batch: Batch
    out_batch: Batch
    gather: np.ndarray  # bus index of each input's source (-1: unconnected)
    groups: list[tuple] = field(default_factory=list)  # Jacobi: (lcm, dst, src, scale or None)
    steps: int = 0
    other_inputs: list[Port] = field(default_factory=list)
    other_outputs: list[Port] = field(default_factory=list)
    transform: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # Real inputs: (index, factor, offset)

    def signals(self, kind: str) -> list[tuple[str, str, np.ndarray, int]]:
        """``(name, FMI type, values array, index)`` of every ``"inputs"`` or ``"outputs"`` signal.

        The type is the variable's own (``Enumeration`` stays ``Enumeration``).
        """
        names, values = (self.input_names, self.inputs) if kind == "inputs" else (self.output_names, self.outputs)
        ports = self.other_inputs if kind == "inputs" else self.other_outputs
        variables = self.instance.variables
        out = [(n, "Real", values, j) for j, n in enumerate(names)]
        for p in ports:
            out += [(n, variables[n].type, p.values, j) for j, n in enumerate(p.names)]
        return out

    def value(self, name: str) -> object:
        """The current value of one input or output by name (not for hot paths)."""
        for kind in ("outputs", "inputs"):
            for n, t, values, j in self.signals(kind):
                if n == name:
                    v = values[j]
                    return bool(v) if t == "Boolean" else (v if t == "String" else v.item())
        raise KeyError(f"instance {self.name!r} has no connected input or recorded output {name!r}")
