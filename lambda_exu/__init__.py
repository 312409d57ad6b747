"""lambda-exu: modelling, inversion and control of a flexible parallel lambda manipulator
with Exudyn."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("lambda-exu")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
