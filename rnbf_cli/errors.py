"""The few exception types user mistakes raise; the CLI turns each into one line and an exit code.

Library code never prints or exits: it raises one of these, so batch scripts that import
`rnbf_cli` can catch them, and the CLI maps them to stable exit codes.
"""

from __future__ import annotations

# Exit codes, documented in the README. Stable: batch scripts branch on them.
EXIT_OK = 0
EXIT_INTERNAL = 1  # a bug: a traceback is printed
EXIT_USAGE = 2  # bad flags or config (typer also uses 2 for usage errors)
EXIT_INPUT = 3  # bad input data: missing/corrupt file, missing topic, bad encoding ...
EXIT_EXISTS = 4  # output exists and --force was not given
EXIT_CHECK_FAILED = 5  # a check ran to the end and failed (cbf-check: the robot came too close)
EXIT_CELLS_FAILED = 6  # a sweep ran every cell it could, and some failed (their logs are named)
EXIT_INTERRUPTED = 130  # Ctrl-C / SIGTERM; a checkpoint was written where it applies


class RnbfError(Exception):
    """Base class: a user-facing error with a one-line message."""

    exit_code = EXIT_INTERNAL


class ConfigError(RnbfError):
    """A bad flag, config value or option combination."""

    exit_code = EXIT_USAGE


class InputError(RnbfError):
    """Input data that cannot be used: names the file, topic or frame at fault."""

    exit_code = EXIT_INPUT


class OutputExistsError(RnbfError):
    """Refusing to overwrite an earlier result without --force."""

    exit_code = EXIT_EXISTS


class Interrupted(RnbfError):
    """Stopped by Ctrl-C or SIGTERM; what could be saved (a checkpoint) was saved."""

    exit_code = EXIT_INTERRUPTED


class CellsFailed(RnbfError):
    """A sweep finished its other cells, but some failed: each is named with its log."""

    exit_code = EXIT_CELLS_FAILED
