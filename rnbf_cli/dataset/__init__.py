"""The normalized on-disk dataset every command after `ingest` reads."""
