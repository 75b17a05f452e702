"""Geometry: SE(3), pinhole camera, planes."""
from pipeline.geometry.camera import CameraIntrinsics, deproject_depth, project_points
from pipeline.geometry.plane import Plane, fit_plane_least_squares
from pipeline.geometry.se3 import invert, make_transform, needs_replan, se3_distance, transform_points

__all__ = [
    "CameraIntrinsics", "deproject_depth", "project_points", "Plane", "fit_plane_least_squares",
    "invert", "make_transform", "needs_replan", "se3_distance", "transform_points",
]
