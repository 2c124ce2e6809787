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


class AtLine(str):
    """A problem at a line of a file: ``line`` (1-based) and ``message`` are its fields.

    The string is ``line N: message``, what the error's one-line text shows; the command line
    prints ``FILE:N: message`` from the fields (:func:`located`), never by reading the string.
    """

    line: int
    message: str

    def __new__(cls, line: int, message: str):
        self = super().__new__(cls, f"line {line}: {message}")
        self.line, self.message = line, message
        return self

    def __reduce__(self):  # pickling builds it again from its fields
        return (type(self), (self.line, self.message))


def located(source: object, problem: str) -> str:
    """``source:N: message`` for a problem :class:`AtLine` N, ``source: problem`` for any other."""
    if isinstance(problem, AtLine):
        return f"{source}:{problem.line}: {problem.message}"
    return f"{source}: {problem}"


def with_article(word: str) -> str:
    """``word`` with its indefinite article, for messages: ``a parameter``, ``an output``."""
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"
