"""The package version (one place: ``nerfels.__version__`` and ``nerfels --version`` read it)."""

__version__ = "0.1.0"
