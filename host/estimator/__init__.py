"""Position estimators from beacon bearings: geometry, calibration and the online strategies.

`make_estimator(method, beacons, sigma_rad, batch=1, **options)` is the entry point; see
host.estimator.estimators for the interface and the strategy names (METHODS).
"""

from host.estimator import (
    intkf,  # noqa: F401 (registers mins-fixed-int)
    single,  # noqa: F401 (registers the batch-1 float path)
)
from host.estimator.calibration import (
    calibrate_rc,
    default_calibration_locations,
    pair_average_fix,
    rc_from_fixes,
)
from host.estimator.estimators import (
    METHODS,
    Estimate,
    Estimator,
    EstimatorOptions,
    make_estimator,
)
from host.estimator.geometry import (
    bearings_to,
    crlb_covariance,
    crlb_rmse,
    fisher_information,
    pair_indices,
    sensitivity,
    sensitivity_map,
    triangulate_pairs,
    validate_beacons,
    wrap_angle,
)
from host.estimator.mlfix import min_s_fix, ml_fix

__all__ = [
    "METHODS",
    "Estimate",
    "Estimator",
    "EstimatorOptions",
    "make_estimator",
    "calibrate_rc",
    "rc_from_fixes",
    "default_calibration_locations",
    "pair_average_fix",
    "bearings_to",
    "crlb_covariance",
    "crlb_rmse",
    "fisher_information",
    "pair_indices",
    "sensitivity",
    "sensitivity_map",
    "triangulate_pairs",
    "validate_beacons",
    "wrap_angle",
    "min_s_fix",
    "ml_fix",
]
