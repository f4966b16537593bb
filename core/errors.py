"""Exceptions with messages meant for users (printed by the CLI without a traceback)."""


class ActionbenchError(Exception):
    """Base of every error the CLI prints as ``error: <message>`` with exit code 2."""


class RegistryError(ActionbenchError):
    pass


class ConfigError(ActionbenchError):
    """A config file or override is invalid; the message names the file, field, value and reason."""


class ResultsError(ActionbenchError):
    """A results folder is corrupted or incomplete; the message names the file."""


class CheckpointError(ActionbenchError, ValueError):
    """A checkpoint or exported policy is unreadable, corrupted or does not fit what it is
    used for (task, action space, observation shapes); the message names the file."""


class OutputError(ActionbenchError):
    """An output path cannot be written (not a regular file or folder, or an OS error);
    the message names the path. Nothing is left half-written."""


class LockError(ActionbenchError):
    """A results folder is being written by another process (its lock names the holder)."""
