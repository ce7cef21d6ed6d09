"""The NTHMP benchmark data readers, now in :mod:`tsunami_io.nthmp` (shared by the stages);
this module re-exports them for the code and tests that import ``swe_stage.nthmp``."""

from tsunami_io.nthmp import *  # noqa: F403
from tsunami_io.nthmp import (  # noqa: F401
    BEACH_COT_BETA,
    BP1_H_OVER_D,
    BP7_GAUGE_POSITIONS,
    BP7_GRID_SPACING,
    ENV_VAR,
    Bp01Profiles,
    Bp01TimeSeries,
    Bp04LabRunup,
    Bp04Profile,
    Bp07Bathymetry,
    Bp07Gauges,
    Bp07ObservedRunup,
    FloatArray,
    Series,
    __all__,
    bp01_profiles,
    bp01_timeseries,
    bp04_lab_runup,
    bp04_profile,
    bp04_profile_times,
    bp07_bathymetry,
    bp07_gauges,
    bp07_incident_wave,
    bp07_observed_runup,
    data_dir,
)
