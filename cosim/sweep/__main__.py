"""``python -m cosim.sweep [--runs N] [--stop-time S] [--workers N ...] [--repeats N]``: the sweep benchmark."""

import os
import sys

from cosim.fmi import FmuLibrary
from cosim.sweep.bench import main

code = main()
sys.stdout.flush()
sys.stderr.flush()
if FmuLibrary.needs_hard_exit():
    os._exit(code)  # this process ran pythonfmu's binary (PITFALLS pythonfmu 9)
sys.exit(code)
