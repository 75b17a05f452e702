"""Late-bound access to the pipeline stages other parts provide.

Each accessor imports its module on first use. When the module is not in this build the route
answers 501 with the reason (never a made-up result). Loaded models are cached per process.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import threading
from pathlib import Path
from typing import Any

__all__ = ["Unavailable", "require", "available", "present", "default_robot", "load_detector"]


class Unavailable(RuntimeError):
    """A pipeline stage this request needs is not in this build (answered as HTTP 501)."""


def require(module: str, attribute: str) -> Any:
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and (module == exc.name or module.startswith(exc.name + ".")):
            raise Unavailable(f"{module}.{attribute} is not available in this build (module {exc.name} not found)") from None
        raise
    try:
        return getattr(mod, attribute)
    except AttributeError:
        raise Unavailable(f"{module}.{attribute} is not available in this build ({module} has no {attribute})") from None


def available(module: str, attribute: str) -> bool:
    try:
        require(module, attribute)
        return True
    except Unavailable:
        return False


def present(module: str) -> bool:
    """Whether ``module``'s source is in this build, without importing it (torch, pinocchio are slow)."""
    import pipeline

    parts = module.split(".")
    if parts[0] != "pipeline":
        return importlib.util.find_spec(module) is not None
    root = Path(pipeline.__file__).parent.joinpath(*parts[1:])
    return root.with_suffix(".py").is_file() or (root / "__init__.py").is_file()


_robot_lock = threading.Lock()


@functools.lru_cache(maxsize=1)
def _default_robot():
    return require("pipeline.robot.model", "load_default_robot")()


def default_robot():
    with _robot_lock:
        return _default_robot()


@functools.lru_cache(maxsize=8)
def robot_from_urdf(path: str):
    return require("pipeline.robot.model", "RobotModel").from_urdf(path)


_detector_lock = threading.Lock()


@functools.lru_cache(maxsize=2)
def _detector(name: str):
    if name == "prior":
        return None  # detect_handle's own prior-projection detector
    if name == "torch":
        from app.core.config import get_settings

        network = get_settings().detector_network
        return require("pipeline.perception.detectors.shipped", "load_default_detector")(network=network)
    raise ValueError(f"detector: unknown detector {name!r}; expected prior or torch")


def load_detector(name: str):
    with _detector_lock:
        return _detector(name)
