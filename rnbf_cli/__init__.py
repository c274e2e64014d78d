"""rnbf: real-time RGB-D neural barrier functions from recorded datasets.

The Python API (api.py): `ingest`, `train`, `load_run` and `cbf_check`, with the CLI's defaults.
Importing the package or any of its modules changes nothing process-wide (process.py).
"""

from rnbf_cli.api import cbf_check, ingest, load_run, train
from rnbf_cli.process import configure_process
from rnbf_cli.version import __version__

__all__ = ["__version__", "cbf_check", "configure_process", "ingest", "load_run", "train"]
