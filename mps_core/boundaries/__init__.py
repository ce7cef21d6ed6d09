"""Open boundaries of the MPS stages: the edge frame, the inflow/outflow buffer driven by
a handoff file or by a constant state, and the particle life cycle they drive.

See :mod:`mps_core.boundaries.frame` (the local frame of a straight edge in the stage-1
frame), :mod:`mps_core.boundaries.forcing` (the water level and velocity imposed along an
edge, from a handoff file or constant) and :mod:`mps_core.boundaries.buffer` (the buffer
strip and its particles).
"""

from mps_core.boundaries.buffer import OpenBoundary
from mps_core.boundaries.forcing import ConstantForcing, EdgeForcing, HandoffForcing
from mps_core.boundaries.frame import EdgeFrame

__all__ = ["ConstantForcing", "EdgeForcing", "EdgeFrame", "HandoffForcing", "OpenBoundary"]
