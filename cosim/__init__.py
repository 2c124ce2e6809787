"""Multi-rate FMI co-simulation master, MCAP recorder and command line for the quadcopter FMUs."""

__version__ = "0.1.0"
