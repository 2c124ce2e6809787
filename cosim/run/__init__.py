"""A scenario run with its observers; signals and stops; the progress bar."""
