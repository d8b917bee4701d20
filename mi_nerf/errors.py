"""Errors in what the user gave: a bad file, option or parameter.

The command line reports these as one line ``mi-nerf: error: ...`` with exit status 2;
anything else is a bug and keeps its traceback. Each subclasses the built-in exception it
stands for, so ``except ValueError`` (or ``FileNotFoundError``, ``FileExistsError``)
still catches it.
"""


class UserError(Exception):
    """Base class: the message names the file, option or parameter at fault."""


class InputError(UserError, ValueError):
    """A malformed value: an option, a parameter, the contents of a file."""


class MissingFileError(UserError, FileNotFoundError):
    """A file or folder that should exist does not."""


class ExistsError(UserError, FileExistsError):
    """Refusing to overwrite what is already on disk."""
