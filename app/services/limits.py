"""The upload limits of the settings (core/config.py, docs/api.md "Limits") as the pipeline's limit dataclasses:
pipeline/ takes its bounds as arguments and never reads the service's settings."""

from __future__ import annotations

from app.core.config import Settings
from pipeline.io.archive import ArchiveLimits
from pipeline.io.capture import CaptureLimits
from pipeline.io.ros_map import MapLimits

__all__ = ["capture_limits", "map_limits", "recording_limits"]

_MB = 2**20


def capture_limits(settings: Settings) -> CaptureLimits:
    return CaptureLimits(max_frames=settings.capture_max_frames, max_pixels=settings.capture_max_pixels,
                         max_decompressed_bytes=int(settings.capture_max_decompressed_mb * _MB),
                         max_members=settings.capture_max_arrays)


def map_limits(settings: Settings) -> MapLimits:
    return MapLimits(max_yaml_bytes=int(settings.map_max_yaml_kb * 1024), max_yaml_depth=settings.map_max_yaml_depth,
                     max_image_pixels=settings.map_max_image_pixels)


def recording_limits(settings: Settings) -> ArchiveLimits:
    disk = int(settings.recording_max_disk_mb * _MB)
    return ArchiveLimits(max_members=settings.recording_max_zip_members, max_member_bytes=disk, max_total_bytes=disk)
