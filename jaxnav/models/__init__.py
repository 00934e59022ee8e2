"""What learns: depth-frame backbones, a hand-written ConvLSTM, DroneActionNet and its streaming step."""

from jaxnav.models.config import MODEL, ModelSpec
from jaxnav.models.net import (
    BIRDS,
    ODOMETRY_DIM,
    DroneActionNet,
    build_model,
    check_model_config,
    clearance_directions,
    count_params,
    flight_only,
    memory_spec,
    normalize_depth,
    over_prior,
    pool,
    with_coordinates,
)

__all__ = [
    'BIRDS',
    'MODEL',
    'ODOMETRY_DIM',
    'DroneActionNet',
    'ModelSpec',
    'build_model',
    'check_model_config',
    'clearance_directions',
    'count_params',
    'flight_only',
    'memory_spec',
    'normalize_depth',
    'over_prior',
    'pool',
    'with_coordinates',
]
