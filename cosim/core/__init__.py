"""The FMI core: the FMU adapter over fmpy, system files, wiring, the multi-rate master, events."""
