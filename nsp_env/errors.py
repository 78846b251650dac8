"""The project's error hierarchy: every error nsp-env raises for bad input is an `NSPEnvError`.

`NSPEnvError` is a ``ValueError``, so code that catches ``ValueError`` keeps working; the
subclasses that existed before it keep their names and their other bases (``FileNotFoundError``
for missing data, ``RuntimeError`` for `SpawnError` and `VideoWriterError`). The classes live in
the modules that raise them; `hierarchy` imports those modules and lists them all, and
``python -m nsp_env.errors`` prints the table that docs/errors.md carries (a test checks that the
page lists every class).

`excerpt` bounds what a message quotes of a bad value: a user's 10^9-item list or a 100 MB
string must never be printed whole.
"""

from __future__ import annotations

import importlib
import reprlib
from typing import Any

#: Modules that define project errors (imported by `hierarchy`).
ERROR_MODULES = (
    "nsp_env.errors",
    "nsp_env.paths",
    "nsp_env.scenes.scene",
    "nsp_env.scenes.limits",
    "nsp_env.env.parallel_env",
    "nsp_env.env.spawning",
    "nsp_env.models.checkpoint",
    "nsp_env.datasets.errors",
    "nsp_env.render.video",
)
#: Most characters of a bad value an error message quotes.
EXCERPT_CHARS = 80


class NSPEnvError(ValueError):
    """Base class of every nsp-env error: bad input, named with its fix in the message."""


class ConfigError(NSPEnvError):
    """An argument of an env, simulator or ``reset`` call has the wrong type or range
    (``n_agents``, ``learned_agents``, ``seed``, reset options, a misspelt keyword)."""


_REPR = reprlib.Repr()
_REPR.maxlevel = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 6
_REPR.maxstring = _REPR.maxother = EXCERPT_CHARS
_REPR.maxlong = 40


def excerpt(value: Any, limit: int = EXCERPT_CHARS) -> str:
    """``repr(value)`` cut to at most ``limit`` characters (nesting and lengths bounded first,
    so a huge value costs no more time or memory than a small one)."""
    try:
        text = _REPR.repr(value)
    except Exception:  # a hostile __repr__: say what it is, not what it prints
        text = f"<{type(value).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def hierarchy() -> list[type[NSPEnvError]]:
    """Every project error class, depth first from `NSPEnvError`, sorted by name per level."""
    for name in ERROR_MODULES:
        importlib.import_module(name)
    seen: list[type[NSPEnvError]] = []

    def visit(cls: type) -> None:
        if cls in seen:
            return
        seen.append(cls)
        for sub in sorted(cls.__subclasses__(), key=lambda c: c.__name__):
            if sub.__module__.startswith("nsp_env"):
                visit(sub)

    visit(NSPEnvError)
    return seen


def hierarchy_table() -> str:
    """The markdown table of `hierarchy` that docs/errors.md carries."""
    rows = ["| error | bases | module | what it means |", "| --- | --- | --- | --- |"]
    for cls in hierarchy():
        bases = ", ".join(f"`{b.__name__}`" for b in cls.__bases__)
        doc = " ".join((cls.__doc__ or "").split()).split(". ")[0].rstrip(".")
        rows.append(f"| `{cls.__name__}` | {bases} | `{cls.__module__}` | {doc} |")
    return "\n".join(rows)


if __name__ == "__main__":  # run as a script this file is __main__: use the imported module
    from nsp_env import errors

    print(errors.hierarchy_table())
