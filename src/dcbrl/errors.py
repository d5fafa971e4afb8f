"""The one base class of bad user input (standard library only: the CLI imports it cheaply)."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input (a file, a path or a value); the message names what is wrong and why.

    The command line prints the message and exits with status 2; the specific errors
    (`ScenarioError`, `ConfigError`, `TeamFileError`, `StoreError`, `ReportError`,
    `BackendUnavailable`, the CLI's `UsageError`) derive from it.
    """
