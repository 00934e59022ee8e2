"""Models: depth-frame backbones, a hand-written ConvLSTM, and DroneActionNet."""

from jaxnav.models.backbones import MobileNetV3Small, SmallCNN, make_backbone
from jaxnav.models.convlstm import ConvLSTM, ConvLSTMCell, zero_carry
from jaxnav.models.net import (
    ODOMETRY_DIM,
    ODOMETRY_SCALE,
    VICTIM_CHANGE_GAIN,
    VICTIM_SCALE_M,
    DroneActionNet,
    build_model,
    count_params,
    default_model_config,
    normalize_depth,
    normalize_victim,
    validate_model_config,
    with_coordinates,
)

__all__ = [
    'ConvLSTM',
    'ConvLSTMCell',
    'DroneActionNet',
    'MobileNetV3Small',
    'ODOMETRY_DIM',
    'ODOMETRY_SCALE',
    'SmallCNN',
    'VICTIM_CHANGE_GAIN',
    'VICTIM_SCALE_M',
    'build_model',
    'count_params',
    'default_model_config',
    'make_backbone',
    'normalize_depth',
    'normalize_victim',
    'validate_model_config',
    'with_coordinates',
    'zero_carry',
]
