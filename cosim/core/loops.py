"""The master's tick loops, one per coupling (Gauss-Seidel and Jacobi), and the value transfers
they make: what :meth:`Execution.run <cosim.core.master.Execution.run>` runs between start and
finish. The semantics are written in the module docstring of :mod:`cosim.core.master`; this is
the hot path, so its comments say where a cheaper call was chosen on purpose.
"""

from __future__ import annotations

import math

import numpy as np

from cosim.core.hooks import NonFiniteError, RunInterrupted, _stop_request
from cosim.core.slot import Port, Slot
from cosim.core.wiring import NS


class TickLoops:
    """The loops of :class:`~cosim.core.master.Execution` (a base class of it: they use its buses,
    slots, phases and observers). ``_compiled``: the compiled loop that runs the ticks instead
    (:mod:`cosim.core.cloop`), the bodies below serving the ticks it leaves to Python; None: these
    loops run every tick."""

    _compiled = None

    def _pull(self, s: Slot) -> None:
        """Gauss-Seidel: read every connected input from the buses and set it, one call per type."""
        if s.gather.size:
            self.bus.take(s.gather, out=s.inputs)  # the method: numpy's np.take wrapper costs more than the copy
            if s.transform is not None:
                idx, factor, offset = s.transform
                s.inputs[idx] = s.inputs[idx] * factor + offset
            s.instance.set_batch(s.in_batch)
        if s.other_inputs:
            buses = self.buses
            for p in s.other_inputs:
                buses[p.type].take(p.gather, out=p.values)
                self._set_port(s, p)

    @staticmethod
    def _set_port(s: Slot, p: Port) -> None:
        if p.type == "String":
            p.batch.values[:] = [v.encode("utf-8") for v in p.values]
        s.instance.set_batch(p.batch)

    @staticmethod
    def _get(s: Slot) -> None:
        """Read an instance's outputs into the buses: one get per FMI type."""
        s.instance.get_batch(s.out_batch)
        if s.other_outputs:
            TickLoops._get_other(s)

    @staticmethod
    def _get_other(s: Slot) -> None:
        inst = s.instance
        for p in s.other_outputs:
            inst.get_batch(p.batch)
            if p.type == "String":  # the FMU owns the returned strings until its next call: copy now
                p.values[:] = [b.decode("utf-8", "replace") if b is not None else "" for b in p.batch.values]

    def _check_bus(self, t_ns: int) -> None:
        """Stop with NonFiniteError if any output is NaN or infinite (one sum per tick)."""
        bus = self.bus
        if math.isfinite(np.add.reduce(bus)):  # the ufunc itself: ndarray.sum's wrapper costs more
            return
        bad = np.flatnonzero(~np.isfinite(bus))
        if bad.size == 0:  # a finite sum that overflowed
            return
        j = int(bad[0])
        for s in self.slots:
            start = s.outputs.__array_interface__["data"][0] - bus.__array_interface__["data"][0]
            k = j - start // 8
            if 0 <= k < s.outputs.size:
                raise NonFiniteError(s.name, s.output_names[k], float(bus[j]), (t_ns - self.start_ns) / NS)

    def _ticks(self, progress):
        base, start = self.base_ns, self.start_ns
        n_ticks = (self.stop_ns - start) // base
        every = max(1, round(self.progress_interval * NS / base))  # ticks between advanced() calls
        manip = self.manipulators
        stop = _stop_request
        for n in range(n_ticks):
            t_ns = start + n * base
            self.time_ns = t_ns
            if stop:
                raise RunInterrupted(stop[-1], (t_ns - start) / NS)
            if manip:
                for m in manip:
                    m.before_tick(self, n, t_ns)
            yield n, t_ns
            if progress and n % every == 0:
                for o in progress:
                    o.advanced(self, t_ns)
        self.time_ns = self.stop_ns

    def _phases(self, *groups: list[Slot]) -> list[tuple[list[Slot], ...]]:
        """For each tick phase n mod lcm(decimations), the active members of each group.

        Precomputed so that the loop neither tests every instance's decimation nor builds lists.
        """
        period = math.lcm(*(s.decimation for s in self.slots))
        return [tuple([s for s in g if n % s.decimation == 0] for g in groups) for n in range(period)]

    def _run_gauss_seidel(self, samplers, progress) -> None:
        others = [s for s in self.slots if not s.feedthrough]
        phases = self._phases(others, self.order, self.slots)
        period = len(phases)
        tick = self._gauss_seidel_tick

        def body(n: int, t_ns: int) -> None:
            tick(t_ns, phases[n % period], samplers)

        if self._compiled is not None:  # the compiled loop, with this body for the ticks it leaves to Python
            self._compiled.run(body)
        else:
            for n, t_ns in self._ticks(progress):
                tick(t_ns, phases[n % period], samplers)
        # final communication point: outputs at the stop time, no step
        pull = self._pull
        for s in others:
            self._get(s)
        for s in self.order:
            pull(s)
            self._get(s)
        for s in others:
            pull(s)
        if self.check_finite:
            self._check_bus(self.stop_ns)
        self._final_samples(samplers, progress)

    def _gauss_seidel_tick(self, t_ns: int, phase, samplers) -> None:
        """One tick of Gauss-Seidel: outputs and inputs of this instant, samples, steps."""
        t = t_ns / NS
        state_like, feedthrough, active = phase
        pull = self._pull
        get_other = self._get_other
        # outputs of this instant: a state-like instance publishes what its last step
        # reached only now, at its own communication point (zero-order hold in between)
        for s in state_like:
            s.instance.get_batch(s.out_batch)
            if s.other_outputs:
                get_other(s)
        for s in feedthrough:
            pull(s)
            s.instance.get_batch(s.out_batch)
            if s.other_outputs:
                get_other(s)
        for s in state_like:
            pull(s)
        self._sample_and_step(t_ns, t, active, samplers)

    def _sample_and_step(self, t_ns: int, t: float, active, samplers) -> None:
        """The check of the bus, the samples of this instant, the steps from it (both couplings)."""
        if self.check_finite:
            self._check_bus(t_ns)
        for s in active:
            for o in samplers:
                o.sample(self, s, t_ns)
        for s in active:
            s.instance.do_step(t, s.step_ns / NS)
            s.steps += 1

    def _final_samples(self, samplers, progress) -> None:
        """The last communication point: every instance sampled at the stop time, no step."""
        for s in self.slots:
            for o in samplers:
                o.sample(self, s, self.stop_ns)
        for o in progress:
            o.advanced(self, self.stop_ns)

    def _transfer(self, n: int) -> None:
        bus = self.bus
        for s in self.slots:
            changed = False
            for L, dst, src, scale in s.groups:
                if n % L == 0:
                    if scale is None:
                        s.inputs[dst] = bus[src]
                    else:
                        s.inputs[dst] = bus[src] * scale[0] + scale[1]
                    changed = True
            if changed:
                s.instance.set_batch(s.in_batch)
            if s.other_inputs:
                for p in s.other_inputs:
                    changed = False
                    for L, dst, src in p.groups:
                        if n % L == 0:
                            p.values[dst] = self.buses[p.type][src]
                            changed = True
                    if changed:
                        self._set_port(s, p)

    def _run_jacobi(self, samplers, progress) -> None:
        phases = self._phases(self.slots)
        period = len(phases)
        tick = self._jacobi_tick

        def body(n: int, t_ns: int) -> None:
            tick(n, t_ns, phases[n % period][0], samplers)

        if self._compiled is not None:
            self._compiled.run(body)
        else:
            for n, t_ns in self._ticks(progress):
                tick(n, t_ns, phases[n % period][0], samplers)
        n_final = (self.stop_ns - self.start_ns) // self.base_ns
        self._transfer(n_final)
        if self.check_finite:
            self._check_bus(self.stop_ns)
        self._final_samples(samplers, progress)

    def _jacobi_tick(self, n: int, t_ns: int, active, samplers) -> None:
        """One tick of Jacobi: the transfers due, samples, steps, outputs after the steps."""
        if n:
            self._transfer(n)
        self._sample_and_step(t_ns, t_ns / NS, active, samplers)
        for s in active:
            s.instance.get_batch(s.out_batch)
            if s.other_outputs:
                self._get_other(s)
