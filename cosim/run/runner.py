"""Run a scenario end to end: build the FMUs if stale, co-simulate, record, summarize.

:func:`run_scenario` is what ``cosim run`` does; it returns the summary of docs/design.md
(**contract**: ``scenario``, ``stop_time``, ``log``, ``gains``, ``metrics``, ``wall_s``,
``real_time_factor``; more keys are added).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from cosim.analysis.metrics import TrackingMetrics
from cosim.core.master import ConfigurationError, Execution, Observer
from cosim.core.system import System
from cosim.scenario.load import Scenario
from cosim.scenario.resolve import resolve_system

POSTURE_GAINS = [
    "k1_x",
    "k2_x",
    "k1_y",
    "k2_y",
    "k1_z",
    "k2_z",
    "t_ss_x",
    "zeta_x",
    "t_ss_y",
    "zeta_y",
    "t_ss_z",
    "zeta_z",
]
ATTITUDE_GAINS = ["k1_phi", "k2_phi", "k1_theta", "k2_theta", "k1_psi", "k2_psi"]


@dataclass
class RunResult:
    """The summary (``summary``) and what produced it."""

    summary: dict
    execution: Execution | None = None
    log: Path | None = None
    observers: list[Observer] = field(default_factory=list)
    #: The figures' data collected during the run (``run_scenario(..., figures=True)``), for
    #: :func:`cosim.analysis.plot.plot_data`; None otherwise.
    figures: object | None = None


def default_log_path(scenario: Scenario, logs_dir: str | Path = "logs", *, tag: str | None = None) -> Path:
    """``logs/<scenario>.mcap``, or ``logs/<scenario>-<tag>.mcap`` for a run of another configuration
    (:func:`cosim.scenario.identity.log_tag`), so that it never replaces the log of the scenario as written."""
    return Path(logs_dir) / (f"{scenario.name}-{tag}.mcap" if tag else f"{scenario.name}.mcap")


def _read_gains(ex: Execution) -> dict[str, float]:
    gains = {}
    for inst, names in (("posture", POSTURE_GAINS), ("attitude", ATTITUDE_GAINS)):
        try:
            slot = ex.slot(inst)
        except KeyError:
            continue
        present = [n for n in names if n in slot.instance.variables]
        gains.update({k: float(v) for k, v in slot.instance.get_values(present).items()})
    return gains


def run_scenario(
    scenario: Scenario,
    *,
    log: str | Path | None = None,
    record: bool = True,
    fmu_dir: str | Path | None = None,
    progress: bool = False,
    extra_observers: list[Observer] | None = None,
    sinks: list | None = None,
    announce=None,
    figures: bool = False,
    log_writer: str | None = None,
    log_buffer: int | None = None,
    system: System | None = None,
    parameters: dict | None = None,
    writer_process=None,
    instance_pool=None,
) -> RunResult:
    """Co-simulate ``scenario`` and return its summary.

    Parameters
    ----------
    scenario : Scenario
    log : path, optional
        MCAP file to write (default ``logs/<scenario>.mcap``); ignored when ``record`` is False.
    record : bool
        Write the MCAP log.
    fmu_dir : path, optional
        Where the project's FMUs are built (default: ``build_fmu.default_out_dir()``).
    progress : bool
        Show a progress bar on stderr for runs longer than two seconds.
    extra_observers : list, optional
        More observers (they see every sample).
    sinks : list, optional
        Writers with mcap's ``Writer`` interface that receive every message the log gets (the
        live view); they work with or without ``record``.
    announce : callable, optional
        ``announce(message)`` for warnings found before the run starts (an event after the stop
        time); without it they are :class:`UserWarning` warnings.
    figures : bool
        Also collect what the figures draw while the run goes (:class:`cosim.analysis.plot.FigureObserver`,
        memory independent of the run's length) into ``RunResult.figures``, for
        :func:`cosim.analysis.plot.plot_data`: the same figures as :func:`cosim.analysis.plot.plot_log` on the log,
        without reading the log back.
    log_writer : "process", "inline" or None
        Where the log is encoded and written (:class:`~cosim.log.recorder.McapRecorder`'s ``writer``;
        the file is the same); None: ``$COSIM_LOG_WRITER``, else beside the simulation.
    log_buffer : int, optional
        Bytes of the ring between the simulation and the writer process (default 8 MiB).
    system : System, optional
        The scenario's system when the caller resolved it already
        (:func:`cosim.scenario.resolve.resolve_run`); else it is resolved here.
    parameters : dict, optional
        The scenario's overrides already converted to their FMI types
        (:attr:`cosim.scenario.resolve.ResolvedRun.parameters`), which the master sets as they
        are; default: the scenario's values as written, converted by the master.
    writer_process : cosim.log.ring.WriterProcess, optional
        A log writer process the caller started earlier (:func:`cosim.log.ring.start_writer_process`),
        for the recorder; closed if the log is not written by a process.
    instance_pool : cosim.core.fmi.InstancePool, optional
        FMU instances to reuse (reset, not instantiated again) and to give back after the run
        (a sweep worker's); None: instantiated and freed.

    Raises
    ------
    ConfigurationError, FmuError, NonFiniteError, ScenarioError, SystemFileError
        On bad input or a failed run; the log, if any, is finished and readable first.
    """
    if system is None:
        system = resolve_system(scenario, fmu_dir)
    metrics = TrackingMetrics()
    observers: list[Observer] = [metrics]
    log_path = (Path(log) if log is not None else default_log_path(scenario)) if record else None
    recorder = _recorder(scenario, log_path, sinks, log_writer, log_buffer, writer_process)
    if recorder is not None:
        observers.append(recorder)
    figure_observer = None
    if figures:
        from cosim.analysis.figdata import FigureObserver  # not plot: the run never imports matplotlib

        figure_observer = FigureObserver()
        observers.append(figure_observer)
    if progress:
        from cosim.run.progress import ProgressBar

        observers.append(ProgressBar())
    observers += list(extra_observers or [])
    events = _event_manipulator(scenario, recorder, figure_observer)
    wall0 = time.perf_counter()
    ex = Execution(
        system,
        stop_time=scenario.stop_time,
        coupling=scenario.coupling,
        step_sizes=scenario.step_sizes,
        parameters=scenario.parameters if parameters is None else parameters,
        observers=observers,
        manipulators=[events] if events is not None else [],
        pool=instance_pool,
    )
    if events is not None:
        _check_events(events, ex, announce)
    try:
        ex.run()
        gains = _read_gains(ex)
    finally:
        ex.close()
    summary = _summary(scenario, ex, log_path, gains, metrics, time.perf_counter() - wall0, events, recorder)
    return RunResult(
        summary=summary,
        execution=ex,
        log=log_path,
        observers=observers,
        figures=figure_observer.data() if figure_observer is not None else None,
    )


def _recorder(scenario: Scenario, log_path, sinks, log_writer, log_buffer, writer_process):
    """The log's recorder (None when there is neither a log nor a sink; a ``writer_process``
    started for nothing is closed)."""
    if log_path is None and not sinks:
        if writer_process is not None:  # nothing to write
            writer_process.close()
        return None
    from cosim.log.recorder import McapRecorder

    more = {"buffer_bytes": log_buffer} if log_buffer is not None else {}
    if writer_process is not None:
        more["writer_process"] = writer_process
    return McapRecorder(
        log_path,
        sinks=sinks,
        writer=log_writer,
        **more,
        metadata={
            "scenario": scenario.name,
            # JSON, so that any reader of the log can take the values back
            "parameters": json.dumps(scenario.flat_parameters(), sort_keys=True, default=str),
            "coupling": scenario.coupling,
        },
    )


def _event_manipulator(scenario: Scenario, recorder, figure_observer):
    """The scenario's events as a manipulator that tells the log and the figures (None: no events)."""
    if not scenario.events:
        return None
    from cosim.core.events import EventManipulator

    events = EventManipulator(list(scenario.events))
    if recorder is not None:
        events.listeners.append(recorder.event)
    if figure_observer is not None:
        events.listeners.append(figure_observer.event)
    return events


def _check_events(events, ex: Execution, announce) -> None:
    """Refuse events the system cannot take (closing ``ex``); warn of events after the stop time."""
    from cosim.core.events import check_events, late_events

    problems = check_events(events.events, ex)
    if problems:
        ex.close()
        raise ConfigurationError(problems)
    for warning in late_events(events.events, ex.stop_time):
        if announce is not None:
            announce(f"warning: {warning}")
        else:
            warnings.warn(warning, UserWarning, stacklevel=3)


def _summary(scenario: Scenario, ex: Execution, log_path, gains, metrics, wall, events, recorder) -> dict:
    """The run's summary (the contract of :func:`run_scenario`)."""
    duration = ex.duration
    summary = {
        "scenario": scenario.name,
        "stop_time": ex.stop_time,
        "log": str(log_path) if log_path is not None else None,
        "coupling": ex.coupling.value,
        "step_sizes": {s.name: s.step_ns / 1e9 for s in ex.slots},
        "gains": gains,
        "metrics": metrics.result(duration),
        "wall_s": wall,
        "real_time_factor": duration / wall if wall > 0 else math.inf,
        "loop_s": ex.loop_s,  # the tick loop alone: wall_s also holds instantiation and initialization
    }
    if events is not None:
        summary["events"] = [a.as_dict() for a in events.applied]
    if recorder is not None:
        summary["log_messages"] = recorder.messages
        # where the log was encoded and how long the simulation waited for its writer
        summary["log_writer"] = recorder.writer_stats
    if ex.terminated is not None:  # an FMU asked to end the run early (fmi2Discard + fmi2Terminated)
        e = ex.terminated
        summary["terminated"] = {
            "instance": e.instance,
            "time": (ex.time_ns - ex.start_ns) / 1e9,
            "last_successful_time": e.last_successful_time,
            "message": str(e),
        }
    return summary
