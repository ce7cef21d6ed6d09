"""I/O shared by every stage of the pipeline: atomic writes, the handoff boundary format,
``run.json``, CF netCDF attributes, the progress bar, the input checks and signals, and the
bathymetry sources (analytic generators, GEBCO-style netCDF DEMs, the NTHMP data).

``swe_stage`` and ``mps_core`` both import this package and never each other. It depends on
numpy, scipy, xarray and tqdm, and imports nothing of its own at package import: each module
is loaded where it is used (``tsunami_io.handoff`` pulls in xarray, ``tsunami_io.atomic``
the standard library alone).
"""

__all__ = ["atomic", "bathymetry", "cf", "handoff", "inputs", "nthmp", "progress", "runjson",
           "signals"]
