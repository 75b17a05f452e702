"""The standard profile's door mechanics in MuJoCo, one effect per test: the EN 1154 closer and its
backcheck, the latch bolt binding under the leaf's load, the strike that needs the handle held, a
locked door, the push bar's release force, the seal and the rub; the gentle profile unchanged;
impossible doors refused."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from pipeline.physics.closers import EN1154_SIZES, en1154_size
from pipeline.physics.dynamics import (DoorDynamics, DynamicsRanges, force_to_open_n, handle_release_force_n,
                                       nominal_door_dynamics, sample_door_dynamics)
from pipeline.robot.model import load_default_robot
from tests.pipeline.physics.test_world import _case, _push_at_handle, _world

DEG = np.pi / 180.0


@pytest.fixture(scope="module")
def robot():
    return load_default_robot()


def _lever(case, **kw) -> DoorDynamics:
    """A lever door with a real return spring (2 N·m at rest, 3 N·m at full travel)."""
    d = nominal_door_dynamics(case.door, "lever")
    return replace(d, handle_spring_preload=2.0, handle_spring_stiffness=1.0 / d.handle_travel, **kw)


def _size3_closer(**kw) -> dict:
    row = EN1154_SIZES[2]
    m0, m90 = row.min_closing_0_nm, row.min_closing_90_nm
    c = 5.0 * (m0 - m90) / ((np.pi / 2) * np.log(m0 / m90))  # 90° to shut in about 5 s
    return dict(closer_size=3.0, closer_moment_closed_nm=m0, closer_moment_90_nm=m90, closer_efficiency=0.6,
                closer_damping_close_nms=c, closer_damping_open_nms=0.1 * c, latch_zone_rad=10 * DEG,
                latch_zone_damping_nms=0.35 * c, backcheck_from_rad=70 * DEG, backcheck_damping_nms=50.0) | kw


def _run(w, robot, seconds: float, each=None, until=None) -> None:
    for _ in range(int(round(seconds / 0.01))):
        if each is not None:
            each()
        w.command(robot.tuck_q, np.zeros(3))
        w.step(0.01)
        if until is not None and until():
            return


def _handle_dof(w) -> int:
    return w.model.jnt_dofadr[mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_JOINT, "handle_pos")]


def _open_unlatched(w, phi_rad: float, rate: float = 0.0) -> None:
    w.data.eq_active[w._latch] = 0
    w.latched = False
    w.data.qpos[w._hinge_q] = phi_rad
    w.data.qvel[w._hinge_v] = rate
    mujoco.mj_forward(w.model, w.data)


def test_gentle_profile_draws_todays_doors_exactly(robot):
    """Same seed, same numbers as before the standard profile existed (the values are the draw
    of the code before it), and no per-step mechanics in the world."""
    case = _case("lever")
    d = sample_door_dynamics(np.random.default_rng(3), case.door, "lever", DynamicsRanges.gentle())
    before = {'leaf_mass_kg': 29.289520135954685, 'hinge_damping_nms': 0.8993472865926964,
              'hinge_friction_nm': 1.5487811573956647, 'closer_preload_nm': 10.410195721651174,
              'closer_stiffness_nm_per_rad': 3.917292764252378, 'latch_release_fraction': 0.634101605976421,
              'handle_travel': 0.7145602480729996, 'handle_spring_preload': 0.6031888581655316,
              'handle_spring_stiffness': 0.536312427612554, 'catch_force_n': 20.86842285743493,
              'open_stop_rad': 1.8806115154558232}
    assert d == DoorDynamics(**before)
    assert not d.has_mechanics and DynamicsRanges() == DynamicsRanges.gentle()
    assert _world(robot, case, d).mechanics is None


def test_standard_draws_are_seeded_valid_and_sized_by_en1154():
    case = _case("knob")
    ranges = DynamicsRanges.standard()
    draws = [sample_door_dynamics(np.random.default_rng(k), case.door, "knob", ranges) for k in range(60)]
    again = sample_door_dynamics(np.random.default_rng(7), case.door, "knob", ranges)
    assert again == draws[7] and DoorDynamics.from_json(again.to_json()) == again
    closers = [d for d in draws if d.closer_size > 0]
    assert 0.5 < len(closers) / len(draws) < 0.9
    for d in closers:
        row = EN1154_SIZES[int(d.closer_size) - 1]
        assert d.closer_size >= en1154_size(case.door.width, d.leaf_mass_kg)
        assert d.closer_moment_closed_nm >= row.min_closing_0_nm and d.closer_moment_90_nm >= row.min_closing_90_nm
        assert d.backcheck_from_rad > 60 * DEG and d.closer_damping_close_nms > d.latch_zone_damping_nms
    assert all(15.0 <= d.leaf_mass_kg <= 80.0 for d in draws)
    knob_at_full_turn = [d.handle_spring_preload + d.handle_spring_stiffness * d.handle_travel for d in draws]
    assert all(0.3 <= d.handle_spring_preload and t <= 1.05 for d, t in zip(draws, knob_at_full_turn)), "knobs at 0.3-1 N·m"
    assert any(d.locked for d in draws) and all(d.lock_type in (1, 2) for d in draws if d.locked)
    bar = _case("push_bar")
    for k in range(20):
        d = replace(sample_door_dynamics(np.random.default_rng(k), bar.door, "push_bar", ranges), locked=0.0,
                    lock_type=0.0)
        assert 30.0 - 1e-9 <= handle_release_force_n(d, bar.door.handles[0]) <= 80.0 + 1e-9


def test_closer_of_its_size_returns_the_leaf_from_90_and_the_latch_catches_it(robot):
    case = _case("lever")
    dyn = replace(nominal_door_dynamics(case.door, "lever"), hinge_friction_nm=1.0, **_size3_closer())
    w = _world(robot, case, dyn)
    _open_unlatched(w, 90 * DEG)
    t0 = w.time_s
    _run(w, robot, 15.0, until=lambda: w.latched)
    assert w.latched, f"the closer left the leaf at {np.rad2deg(w.leaf_angle()):.1f}°"
    assert 2.0 < w.time_s - t0 < 10.0, "a size 3 closer set to 5 s shuts the leaf in seconds, not at once"
    # the opening moment its efficiency implies: 18 N·m / 0.6 near closed, plus the hinge's friction
    arm = float(np.hypot(*case.door.handles[0].X_DH[:2, 3]))
    assert force_to_open_n(dyn, case.door.handles[0]) == pytest.approx((18.0 / 0.6 + 1.0) / arm, rel=1e-6)


def test_backcheck_slows_a_flung_leaf_past_its_angle(robot):
    case = _case("lever")
    rates = {}
    for backcheck in (0.0, 50.0):
        dyn = replace(nominal_door_dynamics(case.door, "lever"), **_size3_closer(backcheck_damping_nms=backcheck))
        w = _world(robot, case, dyn)
        _open_unlatched(w, 50 * DEG, rate=2.0)
        seen = {}

        def watch():
            for a in (65, 85):
                if a not in seen and w.leaf_angle() > a * DEG:
                    seen[a] = w.leaf_rate()
        _run(w, robot, 1.5, each=watch)
        rates[backcheck] = seen
    free, checked = rates[0.0], rates[50.0]
    assert checked[65] == pytest.approx(free[65], rel=0.05), "before 70° the backcheck does nothing"
    assert 85 in free and (85 not in checked or checked[85] < 0.5 * free[85])


def test_pressed_leaf_binds_the_bolt_at_the_torque_that_frees_a_resting_one(robot):
    case = _case("lever")
    dyn = _lever(case, bolt_friction=0.5, bolt_lever_m=0.02)
    torque = dyn.handle_spring_preload + dyn.handle_spring_stiffness * dyn.latch_release + 0.3
    out = {}
    for press_n in (0.0, 80.0):
        w = _world(robot, case, dyn)
        dof = _handle_dof(w)
        _run(w, robot, 0.5, each=lambda: _push_at_handle(w, case, press_n))

        def turn():
            _push_at_handle(w, case, press_n)
            w.data.qfrc_applied[dof] = torque
        _run(w, robot, 1.0, each=turn)
        out[press_n] = (w.latched, w.handle_position(), w.mechanics.strike_load_nm)
    assert not out[0.0][0], "the resting leaf's bolt retracts"
    assert out[80.0][0] and out[80.0][1] < dyn.latch_release, "the pressed leaf's bolt binds"
    assert out[80.0][2] > 40.0, "the push loads the strike"


def test_strike_needs_the_handle_held_until_the_leaf_has_moved(robot):
    case = _case("lever")
    latched = {}
    for hold in (0.0, 3.0 * DEG):
        w = _world(robot, case, _lever(case, strike_hold_rad=hold))
        dof = _handle_dof(w)

        def turn_and_push():
            _push_at_handle(w, case, 15.0)
            w.data.qfrc_applied[dof] = 5.0
        _run(w, robot, 2.0, each=turn_and_push, until=lambda: w.leaf_angle() > 1.5 * DEG)
        assert not w.latched and w.leaf_angle() > 1.5 * DEG
        w.data.qfrc_applied[dof] = 0.0  # the hand lets the handle go at 1.5°; the push goes on
        _run(w, robot, 0.3, each=lambda: _push_at_handle(w, case, 15.0))
        latched[hold] = w.latched
    assert latched == {0.0: False, 3.0 * DEG: True}


@pytest.mark.parametrize("lock_type", [1.0, 2.0])
def test_locked_door_does_not_open_at_any_handle_torque(robot, lock_type):
    case = _case("lever")
    dyn = _lever(case, locked=1.0, lock_type=lock_type)
    w = _world(robot, case, dyn)
    dof = _handle_dof(w)

    def force():
        _push_at_handle(w, case, 80.0)
        w.data.qfrc_applied[dof] = 20.0  # far above any lever's spring (and the wrist's 5 N·m or so)
    _run(w, robot, 1.5, each=force)
    assert w.latched and w.leaf_angle() < 0.3 * DEG
    turned = w.handle_position() >= dyn.latch_release
    assert turned == (lock_type == 2.0), "a locked bolt blocks the handle, a deadbolt does not"
    assert force_to_open_n(dyn, case.door.handles[0]) == float("inf")


def test_push_bar_releases_at_its_drawn_force_and_not_below(robot):
    case = _case("push_bar", face="-y")
    d = sample_door_dynamics(np.random.default_rng(2), case.door, "push_bar", DynamicsRanges.standard())
    d = replace(d, locked=0.0, lock_type=0.0)
    release_n = handle_release_force_n(d, case.door.handles[0])
    assert 30.0 <= release_n <= 80.0
    for factor, expect_latched in ((0.9, True), (1.1, False)):
        w = _world(robot, case, d)
        dof = w.model.jnt_dofadr[mujoco.mj_name2id(w.model, mujoco.mjtObj.mjOBJ_JOINT, "handle_neg")]

        def press():
            w.data.qfrc_applied[dof] = factor * release_n
        _run(w, robot, 1.0, each=press)
        assert w.latched == expect_latched, f"{factor} × {release_n:.0f} N"


@pytest.mark.parametrize("effect", ["seal", "rub"])
def test_seal_and_rub_resist_only_over_their_angles(robot, effect):
    case = _case("lever")
    fields = (dict(seal_moment_nm=6.0, seal_extent_rad=4 * DEG) if effect == "seal"
              else dict(rub_moment_nm=6.0, rub_extent_rad=20 * DEG))
    extent = fields[f"{effect}_extent_rad"]
    dyn = replace(nominal_door_dynamics(case.door, "lever"), hinge_friction_nm=0.5, **fields)
    arm = float(np.hypot(*case.door.handles[0].X_DH[:2, 3]))
    push_n = 3.5 / arm  # 3.5 N·m: above the hinge's 0.5, below hinge and seal or rub
    moved = {}
    for start in (0.0, extent + 2 * DEG):
        w = _world(robot, case, dyn)
        _open_unlatched(w, start)
        w.disable_latch()
        _run(w, robot, 1.0, each=lambda: _push_at_handle(w, case, push_n))
        moved[start] = w.leaf_angle() - start
    assert moved[0.0] < 0.2 * DEG, f"the {effect} holds the leaf against 3.5 N·m"
    assert moved[extent + 2 * DEG] > 3 * DEG, f"past its extent the {effect} is gone"


def test_impossible_dynamics_are_refused_naming_the_field():
    case = _case("lever")
    d = nominal_door_dynamics(case.door, "lever")
    with pytest.raises(ValueError, match="leaf_mass_kg"):
        replace(d, leaf_mass_kg=-5.0)
    with pytest.raises(ValueError, match="closer_moment_90_nm: the closer cannot close its leaf"):
        replace(d, **_size3_closer(), hinge_friction_nm=4.0, rub_moment_nm=5.0, rub_extent_rad=1.7)
    with pytest.raises(ValueError, match="lock_type: a locked door needs a lock type"):
        replace(d, locked=1.0)
    with pytest.raises(ValueError, match="closer_efficiency"):
        replace(d, **_size3_closer(closer_efficiency=1.5))
    with pytest.raises(ValueError, match="closer_size"):
        replace(d, closer_size=9.0)
