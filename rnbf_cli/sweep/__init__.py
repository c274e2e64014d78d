"""Batch sweeps: a plan of cells (each an ordinary `rnbf` command line or two, with its own
folder), run by one runner on a local process pool or on Ray, resumable cell by cell."""
