"""Localisation: simulated corner LiDARs and an AMCL-style particle filter on a ROS map."""
from pipeline.localisation.lidar import LidarConfig, LidarMount, LidarScan, RayCaster, default_mounts, scan_points_M, simulate_scans
from pipeline.localisation.particle_filter import (LikelihoodField, MotionNoise, ParticleFilter, ParticleFilterConfig,
                                                   Particles, PoseEstimate, sample_omni_motion)

__all__ = ["LidarConfig", "LidarMount", "LidarScan", "RayCaster", "default_mounts", "scan_points_M", "simulate_scans",
           "LikelihoodField", "MotionNoise", "ParticleFilter", "ParticleFilterConfig", "Particles", "PoseEstimate",
           "sample_omni_motion"]
