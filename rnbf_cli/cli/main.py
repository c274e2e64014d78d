"""The `rnbf` entry point. Commands live in sibling modules; heavy imports happen inside them."""

from __future__ import annotations

import os
import signal
import threading
import traceback  # the handler below imports nothing: it may run in the middle of an import

import typer

from rnbf_cli.cli import control, evaluate, export, ingest, render, simulate, sweep, train, view
from rnbf_cli.process import configure_process
from rnbf_cli.version import __version__

app = typer.Typer(
    name="rnbf",
    rich_markup_mode="rich",
    no_args_is_help=True,
    add_completion=False,
    help="Real-time RGB-D neural barrier functions from recorded datasets.\n\n"
    "Exit codes: 0 ok, 1 internal error, 2 bad flags or config, 3 bad input data, "
    "4 output exists (use --force), 5 a check failed (cbf-check), 130 interrupted.",
)


def _version(value: bool):
    if value:
        typer.echo(f"rnbf {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version and exit.")):
    pass


for module in (ingest, train, export, render, evaluate, sweep, control, simulate, view):
    module.register(app)


def _interrupt(signum, frame):
    """SIGTERM and Ctrl-C end a command cleanly, with exit 130: a KeyboardInterrupt that the
    command's error handling turns into its cleanup and exit code.

    Not inside an import, though: commands import torch when they start, and an exception raised
    in the middle of torch's import left it half-built, and the process aborted (exit -6) or died
    of SIGINT (-2) instead of exiting 130. There the signal is sent again 50 ms later, until the
    import is done."""
    if not any(f.f_code.co_filename.startswith("<frozen importlib") for f, _ in traceback.walk_stack(frame)):
        raise KeyboardInterrupt
    again = threading.Timer(0.05, os.kill, (os.getpid(), signum))
    again.daemon = True  # a command that ends first ends as it would have
    again.start()


def main() -> None:
    configure_process()  # before any command imports torch
    signal.signal(signal.SIGTERM, _interrupt)
    signal.signal(signal.SIGINT, _interrupt)
    app()


if __name__ == "__main__":
    main()
