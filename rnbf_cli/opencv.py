"""OpenCV for the package, imported once with the environment kept (thirdparty.py): its loader
prepends its own folder to LD_LIBRARY_PATH, which every child process would inherit."""

from rnbf_cli.thirdparty import environment_kept

with environment_kept():
    import cv2

__all__ = ["cv2"]
