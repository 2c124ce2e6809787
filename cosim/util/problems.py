"""The one base class of the errors that carry every problem found, not only the first."""

from __future__ import annotations

from collections.abc import Iterable


class ProblemsError(ValueError):
    """Every problem found (``problems``, each a sentence a user can act on), and where
    (``source``: a file or a specification, or None).

    Validators collect all problems before raising, so that one run of a command lists them all;
    the command line prints one line per problem (``cosim.commands.common.problems``). The
    message is ``source: p1; p2; ...``.
    """

    def __init__(self, problems: Iterable[str], source: object | None = None):
        self.problems = list(problems)
        self.source = None if source is None else str(source)
        text = "; ".join(self.problems)
        super().__init__(text if self.source is None else f"{self.source}: {text}")
