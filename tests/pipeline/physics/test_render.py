"""MuJoCo's frames of the physics world (pipeline.physics.render): they agree with the ray caster
on a plain door, the robot's own gripper is in them where it is, rendering leaves the simulation
alone, and a renderer that cannot start says why (in a subprocess: MUJOCO_GL is read once)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.execution.perceive import PerceptionConfig, _look_at, camera_facing_handle, render_capture, render_capture_mujoco, world_camera
from pipeline.physics.dynamics import nominal_door_dynamics
from pipeline.physics.render import EGL_PACKAGES
from pipeline.physics.world import build_world
from pipeline.planning.scenarios import COMBINATIONS, make_case
from pipeline.robot.model import load_default_robot
from pipeline.sim.config import Part, SimConfig
from pipeline.sim.render import raycast
from pipeline.sim.scene import scene_for_door

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


@pytest.fixture(scope="module")
def door_world(robot):
    """A plain lever door with its map's walls, the robot tucked at its start, and the ray-cast
    scene of the same door (realistic sensor), and a look pose 0.6 m in front of the handle."""
    case = make_case(5, next(c for c in COMBINATIONS if c == ("ccw", "+y", "lever")))
    handle = case.door.handles[0]
    world = build_world(robot, case.door, nominal_door_dynamics(case.door, handle.type), case.occupancy,
                        case.base_start_xytheta[:2])
    world.reset(case.base_start_xytheta, robot.tuck_q)
    sim = SimConfig(sensor="d435i-realistic")
    scene = scene_for_door(case.door, handle.face, np.random.default_rng(3), sim, wall_thickness_m=0.10)
    X_WC = camera_facing_handle(case.door.X_WD @ handle.X_DH, 0.6, 0.1)
    return world, scene, sim, X_WC


def test_mujoco_and_the_ray_caster_agree_on_a_plain_door(door_world):
    world, scene, sim, X_WC = door_world
    view = world_camera(world, scene, sim).render(world.data, X_WC, sim.K)
    z_rc, part_rc, _, _ = raycast(scene, X_WC, sim.K, sim.image_width, sim.image_height, normals=False)
    leaf_mj, leaf_rc = view.part == Part.LEAF, part_rc == Part.LEAF
    both = leaf_mj & leaf_rc
    assert both.sum() > 0.3 * both.size  # the leaf fills a good part of the frame
    assert both.sum() / (leaf_mj | leaf_rc).sum() > 0.98  # the same pixels
    diff = view.depth_m[both] - z_rc[both]
    assert abs(np.median(diff)) < 0.5e-3 and np.percentile(np.abs(diff), 99) < 3e-3  # noise-free: the same surface
    assert (view.part == Part.HANDLE).sum() == pytest.approx((part_rc == Part.HANDLE).sum(), rel=0.15)

    # through the sensor model: the captures differ by the sensor's noise only
    config = PerceptionConfig(sim=sim)
    cap_mj = render_capture_mujoco(world, scene, X_WC, X_WC, config, np.random.default_rng(1))
    cap_rc = render_capture(scene, X_WC, X_WC, config, np.random.default_rng(1))
    assert cap_mj.depth.shape == cap_rc.depth.shape == (3, sim.image_height, sim.image_width)
    d_mj, d_rc = cap_mj.depth.astype(float) * sim.depth_scale_m, cap_rc.depth.astype(float) * sim.depth_scale_m
    valid = both[None] & (d_mj > 0) & (d_rc > 0)
    assert valid.mean() > 0.25
    z = float(np.median(z_rc[both]))
    rms = float(sim.depth_noise_rms_m(z))
    assert abs(np.median(d_mj[valid] - d_rc[valid])) < max(2e-3, 3 * rms)
    # the sensor's holes: about as many on either renderer's frames
    assert (d_mj[0] == 0).mean() == pytest.approx((d_rc[0] == 0).mean(), abs=0.03)
    # colour is textured, not flat: the leaf's pixels vary well beyond the sensor's colour noise
    assert cap_mj.color[0][both].astype(float).std(axis=0).max() > 4.0


def test_the_robots_own_gripper_is_in_the_frame_where_it_is(door_world):
    world, scene, sim, _ = door_world
    m, d = world.model, world.data
    body = m.body("gripper_base").id
    p_W = d.geom_xpos[int(np.flatnonzero(m.geom_bodyid == body)[0])].copy()  # the gripper's housing, centre
    # a camera 0.35 m off it, looking at it from above and beside
    X_WC = _look_at(p_W + 0.35 * np.array([1.0, 1.0, 1.0]) / np.sqrt(3.0), p_W)
    view = world_camera(world, scene, sim).render(d, X_WC, sim.K)
    p_C = np.linalg.inv(X_WC) @ np.append(p_W, 1.0)
    u, v = (sim.K @ (p_C[:3] / p_C[2]))[:2]
    window = (slice(int(v) - 20, int(v) + 21), slice(int(u) - 20, int(u) + 21))
    robot_px = view.part[window] == Part.CLUTTER  # the robot's label
    assert robot_px.mean() > 0.9
    z = view.depth_m[window][robot_px]
    assert np.all((z > 0.25) & (z < 0.35))  # the housing's near faces, in front of its centre 0.35 m away
    names = {m.body(int(m.geom_bodyid[g])).name for g in np.unique(view.geom[window]) if g >= 0}
    assert "gripper_base" in names
    # the ray caster's scene has no robot: the same pixels see the room behind it
    z_rc, part_rc, _, _ = raycast(scene, X_WC, sim.K, sim.image_width, sim.image_height, normals=False)
    assert not np.any(part_rc[window] == Part.CLUTTER)
    assert np.median(z_rc[window][robot_px]) > 0.5 or np.all(z_rc[window][robot_px] == 0)


def test_rendering_leaves_the_simulation_untouched(robot):
    case = make_case(7, next(c for c in COMBINATIONS if c == ("cw", "-y", "knob")))
    handle = case.door.handles[0]
    dyn = nominal_door_dynamics(case.door, handle.type)
    runs = []
    for render in (False, True):
        world = build_world(robot, case.door, dyn, case.occupancy, case.base_start_xytheta[:2])
        world.reset(case.base_start_xytheta, robot.tuck_q)
        sim = SimConfig(image_width=160, image_height=90)
        scene = scene_for_door(case.door, handle.face, np.random.default_rng(0), sim)
        for k in range(5):
            world.command(robot.tuck_q + 0.05 * k, np.array([0.05, 0.0, 0.0]))
            world.step(0.05)
            if render:
                world_camera(world, scene, sim).render(world.data, world.camera_pose(), sim.K)
        runs.append(np.concatenate([world.data.qpos, world.data.qvel]))
    assert np.array_equal(runs[0], runs[1])


def test_a_symmetric_camera_model_only(door_world):
    world, scene, sim, X_WC = door_world
    K = sim.K.copy()
    K[0, 2] += 5.0
    with pytest.raises(ValueError, match="principal point"):
        world_camera(world, scene, sim).render(world.data, X_WC, K)


def _python(code: str, **env: str) -> subprocess.CompletedProcess:
    full_env = {**os.environ, "PYTHONPATH": str(ROOT), **env}
    full_env.pop("DOORKIT_INVALID_MUJOCO_GL", None)
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=full_env, capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("gl, env", [("bogus", {}), ("disable", {}),
                                     ("egl", {"PYOPENGL_PLATFORM": "glx"})])  # EGL unloadable: no GL
def test_a_renderer_that_cannot_start_says_which_variable_and_packages(gl, env):
    """A value MuJoCo does not know, rendering turned off, or an EGL that cannot load: the physics
    still imports (the ray caster's trials need it), the MuJoCo renderer refuses naming MUJOCO_GL
    and the packages."""
    out = _python("import pipeline.physics.world\n"
                  "from pipeline.physics.render import check_renderer, RendererUnavailable\n"
                  "print('physics imported')\n"
                  "try:\n    check_renderer()\nexcept RendererUnavailable as e:\n    print('REFUSED', e)\n",
                  MUJOCO_GL=gl, **env)
    assert out.returncode == 0, out.stderr
    assert "physics imported" in out.stdout and "REFUSED" in out.stdout
    message = out.stdout.split("REFUSED", 1)[1]
    assert "MUJOCO_GL" in message and repr(gl) in message and "--renderer raycast" in message
    assert all(pkg in message for pkg in EGL_PACKAGES)
    assert all(f"{k}={v!r}" in message for k, v in env.items())  # and the variable that broke it


def test_trials_refuse_a_renderer_that_cannot_start_before_any_trial(tmp_path):
    out = _python("import sys\nfrom pipeline.cli import main\n"
                  f"sys.exit(main(['trials', '--n', '1', '--modes', 'perception', '--renderer', 'mujoco', "
                  f"'--workers', '1', '--no-progress', '--out', {str(tmp_path)!r}]))", MUJOCO_GL="bogus")
    assert out.returncode == 2
    assert "MUJOCO_GL" in out.stderr and "libegl1" in out.stderr
    assert not (tmp_path / "trials.jsonl").exists()


def test_the_default_backend_renders_here():
    """Unset, MUJOCO_GL becomes egl (Mesa's software rasteriser on this CPU machine)."""
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    out = subprocess.run([sys.executable, "-c", "import os, pipeline.physics.render as r; r.check_renderer(); "
                          "print(os.environ['MUJOCO_GL'])"], cwd=ROOT, env={**env, "PYTHONPATH": str(ROOT)},
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "egl"


def test_an_unknown_renderer_is_refused_with_the_choices():
    from pipeline.execution.trial import TrialConfig

    with pytest.raises(ValueError, match="renderer: must be one of .'mujoco', 'raycast'."):
        TrialConfig(renderer="opengl")
