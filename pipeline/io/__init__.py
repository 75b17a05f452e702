"""Input/output: capture bundles, door specs, ROS maps."""
from pipeline.io.capture import Capture, capture_from_arrays, load_capture, save_capture
from pipeline.io.door_spec import DoorSpec, HandleSpec, load_door_spec, make_X_DH, parse_door_spec, save_door_spec

__all__ = ["Capture", "capture_from_arrays", "load_capture", "save_capture", "DoorSpec", "HandleSpec",
           "load_door_spec", "make_X_DH", "parse_door_spec", "save_door_spec"]
