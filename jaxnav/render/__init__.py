"""Depth rendering: batched ray casting of primitive scenes (and a MuJoCo reference)."""

from jaxnav.render.adapter import GeomGroups
from jaxnav.render.primitives import Primitives
from jaxnav.render.raycast import (
    CameraSpec,
    depth_to_mm,
    intrinsics,
    mm_to_depth,
    ray_directions,
    render_depth,
    render_depth_batch,
)

__all__ = [
    'CameraSpec', 'GeomGroups', 'Primitives', 'depth_to_mm', 'intrinsics', 'mm_to_depth',
    'ray_directions', 'render_depth', 'render_depth_batch',
]
