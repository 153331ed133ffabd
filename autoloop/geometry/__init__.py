"""Geometry: Lie groups, pinhole camera, patch transform with Jacobians, trajectory alignment.

    >>> from autoloop.geometry import SE3, Sim3, SO3

Quaternions are Hamilton, scalar last ``[qx, qy, qz, qw]`` everywhere: ``quat_to_matrix`` /
``matrix_to_quat`` in torch, ``autoloop.geometry.pose_rows`` for numpy pose rows and matrices.
"""

from autoloop.geometry._rotation import matrix_to_quat, quat_to_matrix
from autoloop.geometry.lie import SE3, SO3, LieGroup, Sim3

__all__ = ["LieGroup", "SO3", "SE3", "Sim3", "matrix_to_quat", "quat_to_matrix"]
