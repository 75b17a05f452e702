"""Physics: the robot, the door and the walls near it in MuJoCo, with the mechanisms a door has
(hinge damping and friction, a closer, stops, a latch released by the handle or a catch by a
pull, handle return springs), so that plans can be executed against forces rather than drawn.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is first imported, so it is settled
here, before any module of this package imports it: unset, it becomes ``egl`` (headless; Mesa's
software rasteriser where there is no GPU: pipeline.physics.render). A value MuJoCo does not know
would make ``import mujoco`` itself raise and take the physics down with the renderer; it is kept
in :data:`INVALID_MUJOCO_GL` and MuJoCo's rendering disabled, so that the physics and the ray
caster still run and the MuJoCo renderer refuses with a reason (never a silent fallback).
"""

import os
import sys

GL_VARIABLE = "MUJOCO_GL"
# what mujoco/rendering/classic/gl_context.py accepts on Linux (the first five disable rendering)
VALID_MUJOCO_GL = ("disable", "disabled", "off", "false", "0", "enable", "enabled", "on", "true", "1", "glfw", "",
                   "glx", "egl", "osmesa")
_INVALID_KEPT = "DOORKIT_INVALID_MUJOCO_GL"  # the rejected value, for worker processes that inherit "disable"
INVALID_MUJOCO_GL: str | None = os.environ.get(_INVALID_KEPT)

if "mujoco" not in sys.modules:
    _requested = os.environ.get(GL_VARIABLE)
    if _requested is None:
        os.environ[GL_VARIABLE] = "egl"
    elif _requested.lower().strip() not in VALID_MUJOCO_GL:
        INVALID_MUJOCO_GL = _requested
        os.environ[_INVALID_KEPT] = _requested
        os.environ[GL_VARIABLE] = "disable"
