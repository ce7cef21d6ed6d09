"""Stage 1 of the tsunami pipeline: nonlinear shallow-water propagation on nested grids.

The I/O shared with the particle stages (atomic writes, the handoff format, ``run.json``,
CF attributes, the progress bar) lives in :mod:`tsunami_io`; this package never imports
:mod:`mps_core`.
"""

__all__: list[str] = []
