"""The learning half of StablePose in pure torch: PointNet++, relation network, heads."""

from stablepose.model.network import (
    ROTATIONS,
    ROUTE_CONTEXT,
    ROUTE_GROUP,
    ROUTE_OBJECT,
    SYM_CONTINUOUS,
    SYM_DISCRETE,
    SYM_NONE,
    NetworkOutput,
    PatchBatch,
    StablePoseNet,
    matrix_to_quaternion,
    quaternion_to_matrix,
    rotation_6d_to_matrix,
    safe_normalize,
)
from stablepose.model.profiles import PROFILES, NetworkProfile, get_profile

__all__ = [
    "ROTATIONS", "ROUTE_CONTEXT", "ROUTE_GROUP", "ROUTE_OBJECT", "SYM_CONTINUOUS", "SYM_DISCRETE",
    "SYM_NONE", "NetworkOutput", "PatchBatch", "StablePoseNet", "quaternion_to_matrix",
    "matrix_to_quaternion", "rotation_6d_to_matrix", "safe_normalize", "PROFILES",
    "NetworkProfile", "get_profile",
]
