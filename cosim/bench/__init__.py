"""The speed benchmarks: the pipeline side by side, single FMI calls, the sweep."""
