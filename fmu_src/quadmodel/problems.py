"""A parameter problem as data: the parameter's name, its value, what would be right, what is wrong.

Every check of the model package and of the slaves returns :class:`Problem` objects made by
:func:`problem`. A problem is a ``str`` (its sentence), so that the FMU's own path, which logs
problems and joins them into an exception's text, needs nothing else; a host reads its fields
(``name``, ``value``, ``unit``, ``expected``, ``wrong``) and writes its own sentence from them,
so the wording here is no interface.
"""

from __future__ import annotations


class Problem(str):
    """One parameter problem; the string is the sentence the FMU logs (module docstring).

    ``name`` is the parameter, ``value`` the value it has, ``unit`` its unit ("" if none),
    ``expected`` what would be right (``"finite and > 0"``), ``wrong`` what is wrong when that
    is more than "not expected" (a parse error), else None.
    """

    name: str
    value: object
    unit: str
    expected: str
    wrong: str | None

    def __new__(cls, name: str, value: object, expected: str, unit: str = "", wrong: str | None = None):
        shown = f"{name} = {value!r}" + (f" {unit}" if unit else "")
        self = super().__new__(cls, f"{shown}: {wrong}" if wrong else f"{shown} must be {expected}")
        self.name, self.value, self.unit, self.expected, self.wrong = name, value, unit, expected, wrong
        return self

    def __reduce__(self):  # pickling builds it again from its fields, not from the sentence
        return (type(self), (self.name, self.value, self.expected, self.unit, self.wrong))


def problem(name: str, value: object, expected: str, *, unit: str = "", wrong: str | None = None) -> Problem:
    """The one way the model package states a problem: ``name = value [unit] must be expected``."""
    return Problem(name, value, expected, unit, wrong)
