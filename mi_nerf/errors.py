"""Errors in what the user gave: a bad file, option or parameter.

The command line reports these as one line ``mi-nerf: error: ...`` with exit status 2;
anything else is a bug and keeps its traceback. Each subclasses the built-in exception it
stands for, so ``except ValueError`` (or ``FileNotFoundError``, ``FileExistsError``)
still catches it.
"""
import re


class UserError(Exception):
    """Base class: the message names the file, option or parameter at fault."""


class InputError(UserError, ValueError):
    """A malformed value: an option, a parameter, the contents of a file."""


class MissingFileError(UserError, FileNotFoundError):
    """A file or folder that should exist does not."""


class ExistsError(UserError, FileExistsError):
    """Refusing to overwrite what is already on disk."""


def user_cause(error: BaseException):
    """The ``UserError`` behind ``error`` (itself, or one it was raised from: Dr.Jit wraps an
    exception raised inside a custom operation, such as ``mi.render``'s, in a RuntimeError),
    or None. Only explicit causes count: a bug raised while a user error was being handled
    (its ``__context__``) is still a bug."""
    seen = set()
    while error is not None and id(error) not in seen:
        if isinstance(error, UserError):
            return error
        seen.add(id(error))
        error = error.__cause__
    return None


def scene_message(error: Exception) -> str:
    """Mitsuba's message for a scene it could not load, on one line: the Python traceback that
    its parser embeds when a Python plugin (the ``nerf`` integrator) raised is cut down to the
    exception's own message, after the file, line and plugin that Mitsuba names."""
    text = str(error)
    head, found, rest = text.partition("Traceback (most recent call last):")
    if found:
        last = rest.strip().splitlines()[-1] if rest.strip() else ""
        text = f"{head.rstrip()} {last.split(': ', 1)[-1]}"
    text = re.sub(r"\[[\w.]+:\d+\]\s*", "", text)  # Mitsuba's source location, e.g. [parser.cpp:1718]
    return " ".join(text.split())
