"""I/O shared by every stage of the pipeline: atomic writes, the handoff boundary format,
``run.json``, CF netCDF attributes and the progress bar.

``swe_stage`` and ``mps_core`` both import this package and never each other. It depends on
numpy, xarray and tqdm only, and imports nothing of its own at package import: each module
is loaded where it is used (``tsunami_io.handoff`` pulls in xarray, ``tsunami_io.atomic``
the standard library alone).
"""

__all__ = ["atomic", "cf", "handoff", "progress", "runjson"]
