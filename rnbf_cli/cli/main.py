"""The `rnbf` entry point. Commands live in sibling modules; heavy imports happen inside them."""

from __future__ import annotations

import typer

from rnbf_cli import __version__
from rnbf_cli.cli import control, evaluate, export, ingest, render, simulate, sweep, train, view

app = typer.Typer(name="rnbf", rich_markup_mode="rich", no_args_is_help=True, add_completion=False,
                  help="Real-time RGB-D neural barrier functions from recorded datasets.\n\n"
                       "Exit codes: 0 ok, 1 internal error, 2 bad flags or config, 3 bad input data, "
                       "4 output exists (use --force), 5 a check failed (cbf-check), 130 interrupted.")


def _version(value: bool):
    if value:
        typer.echo(f"rnbf {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")):
    pass


for module in (ingest, train, export, render, evaluate, sweep, control, simulate, view):
    module.register(app)


def _sigterm(signum, frame):
    raise KeyboardInterrupt  # SIGTERM ends a command as Ctrl-C does: cleanly, with exit 130


def main() -> None:
    import signal
    signal.signal(signal.SIGTERM, _sigterm)
    app()


if __name__ == "__main__":
    main()
