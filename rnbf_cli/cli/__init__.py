"""Thin typer commands. They parse flags, call library functions and map errors to exit codes."""
