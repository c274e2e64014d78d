"""Viewers: a run (or a training in progress) as a time-indexed Rerun recording."""
