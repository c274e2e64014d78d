"""rnbf: real-time RGB-D neural barrier functions from recorded datasets."""

__version__ = "0.1.0"
