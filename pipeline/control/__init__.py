"""Base control: mecanum kinematics, the paper's PID law with anti-windup, path tracking."""
from pipeline.control.mecanum import MecanumConfig, forward_kinematics, inverse_kinematics, saturate_wheel_speeds
from pipeline.control.pid import PidConfig, PidState, pid_init, pid_law, pid_step
from pipeline.control.tracking import TrackConfig, TrackResult, track_path

__all__ = ["MecanumConfig", "forward_kinematics", "inverse_kinematics", "saturate_wheel_speeds", "PidConfig",
           "PidState", "pid_init", "pid_law", "pid_step", "TrackConfig", "TrackResult", "track_path"]
