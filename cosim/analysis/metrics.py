"""Run metrics computed while the run goes (an observer): tracking error, tilt, energy, effort.

The metrics are named as in the summary of ``cosim run --json`` (**contract**). They need a
vehicle instance (outputs x, y, z, phi, theta, psi) and a reference instance (outputs x_d, y_d,
z_d); the position error is taken at each communication point of the reference, where both are
values of the same instant. Energy is the vehicle's ``energy`` output (rotor shaft energy) at the
stop time; the flight time divides the preset's usable battery energy by the mean electrical power
(shaft power over the preset's motor and ESC efficiency); the figure of merit is the ideal induced
energy over the shaft energy, a plausibility check (0.4-0.7 for real rotors).
"""

from __future__ import annotations

import math

from cosim.core.master import NS, Execution, Observer, Slot


class TrackingMetrics(Observer):
    """Accumulates the metrics of one run; :meth:`result` returns them as a dict."""

    reads_only = True  # beside it the recorder may sample in C (cosim.core.hooks.Observer)

    def __init__(self, *, vehicle: str = "plant", reference: str = "trajectory", commands: str = "attitude"):
        self.vehicle_name, self.reference_name, self.commands_name = vehicle, reference, commands
        self.active = False

    def start(self, ex: Execution) -> None:
        names = {s.name: s for s in ex.slots}
        v, r = names.get(self.vehicle_name), names.get(self.reference_name)
        need_v = ("x", "y", "z", "phi", "theta")
        need_r = ("x_d", "y_d", "z_d")
        self.active = bool(
            v and r and all(n in v.output_names for n in need_v) and all(n in r.output_names for n in need_r)
        )
        if not self.active:
            return
        self._v, self._r = v, r
        self._vi = [v.output_names.index(n) for n in ("x", "y", "z", "phi", "theta")]
        self._ri = [r.output_names.index(n) for n in need_r]
        idx = lambda n: v.output_names.index(n) if n in v.output_names else None  # noqa: E731
        self._energy = idx("energy")
        self._energy_induced = idx("energy_induced")
        self._usable = idx("airframe_usable_energy")
        self._efficiency = idx("airframe_efficiency")
        self._saturation = idx("saturation_count")
        self._extra = {}
        c = names.get(self.commands_name)
        self._c = c
        self._wi = [c.output_names.index(n) for n in ("w1", "w2", "w3", "w4")] if c and "w1" in c.output_names else None
        self._sat = c.output_names.index("saturated") if c and "saturated" in c.output_names else None
        # counters kept by the FMUs, read at the end: {summary name: (slot, output index)}
        self._counters = {}
        for key, inst, out in (
            ("singularity_guards", "posture", "guard_count"),
            ("rotor_command_saturations", self.commands_name, "saturation_count"),
        ):
            slot = names.get(inst)
            if slot is not None and out in slot.output_names:
                self._counters[key] = (slot, slot.output_names.index(out))
        self._t0 = ex.start_ns
        self.n = 0
        self.sum_sq = 0.0
        self.max_err = 0.0
        self.final_err = math.nan
        self.max_tilt = 0.0
        self.max_phi = 0.0
        self.max_theta = 0.0
        self.max_w = 0.0
        self.saturations = 0
        self.err_at = {}
        self.energy = math.nan
        self._seen_vehicle = False

    def sample(self, ex: Execution, slot: Slot, t_ns: int) -> None:
        if not self.active:
            return
        if slot is self._r:
            vo, ro = self._v.outputs, slot.outputs
            x, y, z = (vo[i] for i in self._vi[:3])
            xd, yd, zd = (ro[i] for i in self._ri)
            e = math.sqrt((x - xd) ** 2 + (y - yd) ** 2 + (z - zd) ** 2)
            self.n += 1
            self.sum_sq += e * e
            self.max_err = max(self.max_err, e)
            self.final_err = e
            rel = t_ns - self._t0
            if rel % (10 * NS) == 0 and rel <= 60 * NS:
                self.err_at[rel // NS] = e
        elif slot is self._v:
            vo = slot.outputs
            phi, theta = vo[self._vi[3]], vo[self._vi[4]]
            tilt = math.acos(max(-1.0, min(1.0, math.cos(phi) * math.cos(theta))))
            self.max_tilt = max(self.max_tilt, tilt)
            self.max_phi = max(self.max_phi, abs(phi))
            self.max_theta = max(self.max_theta, abs(theta))
            self._seen_vehicle = True
        elif slot is self._c and self._wi is not None:
            co = slot.outputs
            self.max_w = max(self.max_w, max(co[i] for i in self._wi))
            if self._sat is not None and co[self._sat] > 0:
                self.saturations += 1

    def _read_totals(self) -> None:
        """The vehicle's running totals (energy, saturations, airframe figures) as of its last sample.

        They are outputs the plant accumulates itself, so the last communication point holds them:
        read once here, not at every sample (the bus keeps the last values after the run).
        """
        if not self._seen_vehicle:
            return
        vo = self._v.outputs
        if self._energy is not None:
            self.energy = float(vo[self._energy])
        for key, j in (
            ("energy_induced", self._energy_induced),
            ("usable", self._usable),
            ("efficiency", self._efficiency),
            ("rotor_saturations", self._saturation),
        ):
            if j is not None:
                self._extra[key] = float(vo[j])

    def result(self, stop_time: float) -> dict[str, float]:
        """The metrics by their summary names (empty if the system has no vehicle and reference)."""
        if not self.active:
            return {}
        self._read_totals()
        out = {
            "final_position_error_m": float(self.final_err),
            "rms_position_error_m": math.sqrt(self.sum_sq / self.n) if self.n else math.nan,
            "max_position_error_m": float(self.max_err),
            "max_tilt_rad": float(self.max_tilt),
            "max_abs_phi_rad": float(self.max_phi),
            "max_abs_theta_rad": float(self.max_theta),
        }
        for sec, e in sorted(self.err_at.items()):
            if sec:
                out[f"position_error_at_{sec}s_m"] = float(e)
        if self._energy is not None:
            out["energy_J"] = float(self.energy)
            mean = float(self.energy / stop_time) if stop_time > 0 else math.nan
            out["mean_power_W"] = mean
            x = self._extra
            if "usable" in x and "efficiency" in x and mean > 0:
                # electrical power = shaft power / (motor and ESC efficiency)
                out["mean_electrical_power_W"] = mean / x["efficiency"]
                out["flight_time_min"] = x["usable"] / (mean / x["efficiency"]) / 60.0
            if "energy_induced" in x and self.energy > 0:
                out["induced_energy_J"] = x["energy_induced"]
                out["figure_of_merit"] = x["energy_induced"] / self.energy
            if "rotor_saturations" in x:
                out["rotor_saturations"] = int(x["rotor_saturations"])
        if self._wi is not None:
            out["max_rotor_speed_rad_s"] = float(self.max_w)
            out["saturated_steps"] = int(self.saturations)
        for key, (slot, j) in self._counters.items():
            out[key] = int(slot.outputs[j])
        return out
