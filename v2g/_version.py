"""The single version source of the distribution (read by setuptools and by ``v2g.__version__``)."""

__version__ = "0.1.0"
