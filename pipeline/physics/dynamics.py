"""Door dynamics: what a door spec leaves out and a physical door has (mass, hinge damping and
friction, an optional closer, the latch and its release, handle springs and travel, a catch).

Every number is drawn per trial from ranges stated with units in :class:`DynamicsRanges`, seeded,
so a trial seed reproduces the same door. Two profiles (docs/physics.md gives every range and
its source):

- ``DynamicsRanges.gentle()`` (the default, ``DynamicsRanges()``): interior leaves of 15–40 kg,
  light closers on 40 % of doors, lever return springs of about 0.3–1 N·m, a latch released by
  handle angle alone;
- ``DynamicsRanges.standard()``: doors as the standards and real hardware make them: EN 1154
  closers sized to the leaf on 70 % of doors (with hydraulic damping, backcheck and a latching
  zone), leaves up to fire-door mass, a latch bolt whose retraction binds under the leaf's load
  on the strike, locked doors, real handle springs and push-bar forces, draught seals, rubbing
  leaves and stiff hinges.

Each effect the standard profile adds is its own :class:`DoorDynamics` field whose default is
"off", so a gentle door is exactly the door of before (:mod:`pipeline.physics.door_mechanics`
applies them in the world).
"""

from __future__ import annotations

from dataclasses import MISSING, asdict, dataclass, fields

import numpy as np

from pipeline.io.door_spec import DoorSpec, HandleSpec
from pipeline.physics.closers import EN1154_SIZES, closer_closing_moment_nm, en1154_size

__all__ = ["DynamicsRanges", "DoorDynamics", "MECHANICS", "sample_door_dynamics", "nominal_door_dynamics",
           "mechanics_ranges", "force_to_open_n", "handle_release_force_n", "resisting_moment_nm"]

MECHANICS = ("gentle", "standard")
_DEG = float(np.pi / 180.0)


@dataclass(frozen=True)
class DynamicsRanges:
    """Uniform ranges (lo, hi) for :func:`sample_door_dynamics`.

    leaf_density_kg_m3: leaf mass = density · width · height · thickness, clipped to
    leaf_mass_kg [kg]; hinge_damping_nms [N·m·s/rad]; hinge_friction_nm: dry friction at the
    hinges [N·m]; closer_probability [1]; closer_preload_nm: closing torque of the closer at the
    closed leaf [N·m]; closer_rise: its torque at 90° over that at 0° [1]; latch_release_fraction:
    the share of the handle's travel past which the bolt is out of the strike [1];
    lever_travel_rad, knob_travel_rad [rad], push_bar_travel_m [m]: handle travel to its stop;
    lever_spring_nm, knob_spring_nm [N·m], push_bar_spring_n [N]: return-spring preload at rest;
    handle_spring_rise: spring load at full travel over the preload [1]; catch_force_n: the pull
    a pull bar's catch holds before it lets go [N], measured at the bar; open_stop_rad: the stop
    on the open side [rad].
    """

    leaf_density_kg_m3: tuple[float, float] = (300.0, 650.0)
    leaf_mass_kg: tuple[float, float] = (15.0, 40.0)
    hinge_damping_nms: tuple[float, float] = (0.5, 3.0)
    hinge_friction_nm: tuple[float, float] = (0.3, 2.0)
    closer_probability: float = 0.4
    closer_preload_nm: tuple[float, float] = (4.0, 12.0)
    closer_rise: tuple[float, float] = (1.3, 1.8)
    latch_release_fraction: tuple[float, float] = (0.6, 0.9)
    lever_travel_rad: tuple[float, float] = (float(np.deg2rad(40.0)), float(np.deg2rad(50.0)))
    knob_travel_rad: tuple[float, float] = (float(np.deg2rad(70.0)), float(np.deg2rad(90.0)))
    push_bar_travel_m: tuple[float, float] = (0.012, 0.020)
    lever_spring_nm: tuple[float, float] = (0.3, 1.0)
    knob_spring_nm: tuple[float, float] = (0.15, 0.5)
    push_bar_spring_n: tuple[float, float] = (8.0, 20.0)
    handle_spring_rise: tuple[float, float] = (1.3, 2.0)
    catch_force_n: tuple[float, float] = (15.0, 30.0)
    open_stop_rad: tuple[float, float] = (float(np.deg2rad(100.0)), float(np.deg2rad(115.0)))
    # -- the standard profile's effects (profile "gentle": none of them) ------------------------
    # profile: gentle | standard (standard draws with _sample_standard); push_bar_release_n: the
    # force at the bar that frees the latch [N] (standard: sets the bar's spring);
    # closer_size_up_probability: a closer one EN 1154 size above the leaf's (fire and exterior
    # doors) [1]; closer_adjust: the drawn moment over the size's minimum [1]; closer_efficiency_max [1];
    # closer_closing_time_s: 90° to shut [s]; closer_open_damping_share, latch_zone_damping_share:
    # the opening and latching-zone damping over the closing damping [1]; latch_zone_rad [rad];
    # backcheck_from_rad [rad], backcheck_damping_nms [N·m·s/rad]; bolt_friction [1]; bolt_lever_m:
    # bolt retraction per handle turn [m/rad] (push bar: per bar depression [m/m]); strike_hold_rad
    # [rad]; locked_probability [1]; seal_probability [1], seal_moment_nm [N·m], seal_extent_rad
    # [rad]; rub_probability [1], rub_moment_nm [N·m], rub_extent_rad [rad].
    profile: str = "gentle"
    push_bar_release_n: tuple[float, float] = (30.0, 80.0)
    closer_size_up_probability: float = 0.3
    closer_adjust: tuple[float, float] = (1.0, 1.25)
    closer_efficiency_max: float = 0.85
    closer_closing_time_s: tuple[float, float] = (3.0, 8.0)
    closer_open_damping_share: tuple[float, float] = (0.05, 0.2)
    latch_zone_rad: tuple[float, float] = (5.0 * _DEG, 15.0 * _DEG)
    latch_zone_damping_share: tuple[float, float] = (0.2, 0.5)
    backcheck_from_rad: tuple[float, float] = (65.0 * _DEG, 80.0 * _DEG)
    backcheck_damping_nms: tuple[float, float] = (20.0, 80.0)
    bolt_friction: tuple[float, float] = (0.2, 0.5)
    bolt_lever_m: tuple[float, float] = (0.010, 0.020)
    push_bar_bolt_lever: tuple[float, float] = (0.5, 1.0)
    strike_hold_rad: tuple[float, float] = (0.5 * _DEG, 3.0 * _DEG)
    locked_probability: float = 0.0
    seal_probability: float = 0.0
    seal_moment_nm: tuple[float, float] = (1.0, 5.0)
    seal_extent_rad: tuple[float, float] = (2.0 * _DEG, 6.0 * _DEG)
    rub_probability: float = 0.0
    rub_moment_nm: tuple[float, float] = (1.0, 6.0)
    rub_extent_rad: tuple[float, float] = (10.0 * _DEG, 45.0 * _DEG)

    def __post_init__(self) -> None:
        if self.profile not in MECHANICS:
            raise ValueError(f"profile: must be one of {MECHANICS}, got {self.profile!r}")

    @classmethod
    def gentle(cls) -> "DynamicsRanges":
        """Today's doors (the default): light closers on 40 %, latch by handle angle alone."""
        return cls()

    @classmethod
    def standard(cls) -> "DynamicsRanges":
        """Doors from the standards and real hardware (docs/physics.md gives each range's source)."""
        return cls(profile="standard", leaf_density_kg_m3=(250.0, 900.0), leaf_mass_kg=(15.0, 80.0),
                   hinge_friction_nm=(0.2, 4.0), closer_probability=0.7, lever_spring_nm=(1.0, 2.0),
                   knob_spring_nm=(0.3, 0.7), handle_spring_rise=(1.2, 1.5), catch_force_n=(20.0, 60.0), locked_probability=0.08,
                   seal_probability=0.5, rub_probability=0.2)


def mechanics_ranges(name: str) -> DynamicsRanges:
    """The profile called ``name`` (gentle | standard)."""
    if name not in MECHANICS:
        raise ValueError(f"mechanics: must be one of {MECHANICS}, got {name!r}")
    return DynamicsRanges.standard() if name == "standard" else DynamicsRanges.gentle()


@dataclass(frozen=True)
class DoorDynamics:
    """One physical door. leaf_mass_kg [kg]; hinge_damping_nms [N·m·s/rad]; hinge_friction_nm
    [N·m]; closer_preload_nm [N·m] (0: no closer) and closer_stiffness_nm_per_rad [N·m/rad]
    (the gentle closer: torque = preload + stiffness · angle, closing); latch_release_fraction [1];
    handle_travel [rad for lever/knob, m for push bar, 0 for pull bar]; handle_spring_preload
    [N·m or N] and handle_spring_stiffness [N·m/rad or N/m]; catch_force_n [N] (pull bar);
    open_stop_rad [rad].

    The standard profile's effects (each off at its default):
    closer_size: EN 1154 size 1–6 (0: no such closer); closer_moment_closed_nm,
    closer_moment_90_nm: its closing moment at 0° and 90° [N·m]; closer_efficiency: closing over
    opening moment [1] (the loss acts as friction); closer_damping_open_nms,
    closer_damping_close_nms: hydraulic damping opening and closing [N·m·s/rad];
    latch_zone_rad [rad], latch_zone_damping_nms [N·m·s/rad]: the last degrees of closing, damped
    less (the latching speed); backcheck_from_rad [rad], backcheck_damping_nms [N·m·s/rad]: added
    damping opening past that angle; bolt_friction [1], bolt_lever_m [m/rad, push bar m/m]: the
    bolt's friction in the strike and its retraction per handle motion, so the handle meets
    bolt_friction · (strike load / leaf width) · bolt_lever_m of dry friction; strike_hold_rad
    [rad]: a bolt let go before the leaf has opened this far drops back into the strike;
    locked (0/1) with lock_type (1: the latch bolt is locked, the handle does not turn; 2: a
    deadbolt, the handle turns but the leaf stays); seal_moment_nm [N·m] over seal_extent_rad
    [rad]: a draught seal's drag, falling to 0 at the extent; rub_moment_nm [N·m] over
    rub_extent_rad [rad]: a leaf rubbing its frame."""

    leaf_mass_kg: float
    hinge_damping_nms: float
    hinge_friction_nm: float
    closer_preload_nm: float
    closer_stiffness_nm_per_rad: float
    latch_release_fraction: float
    handle_travel: float
    handle_spring_preload: float
    handle_spring_stiffness: float
    catch_force_n: float
    open_stop_rad: float
    # -- the standard profile's effects; every default is "off" (the gentle door) ----------------
    closer_size: float = 0.0
    closer_moment_closed_nm: float = 0.0
    closer_moment_90_nm: float = 0.0
    closer_efficiency: float = 1.0
    closer_damping_open_nms: float = 0.0
    closer_damping_close_nms: float = 0.0
    latch_zone_rad: float = 0.0
    latch_zone_damping_nms: float = 0.0
    backcheck_from_rad: float = 0.0
    backcheck_damping_nms: float = 0.0
    bolt_friction: float = 0.0
    bolt_lever_m: float = 0.0
    strike_hold_rad: float = 0.0
    locked: float = 0.0
    lock_type: float = 0.0
    seal_moment_nm: float = 0.0
    seal_extent_rad: float = 0.0
    rub_moment_nm: float = 0.0
    rub_extent_rad: float = 0.0

    def __post_init__(self) -> None:
        _check_dynamics(self)

    @property
    def has_mechanics(self) -> bool:
        """Whether any of the standard profile's effects is on (else the world runs as before)."""
        return any(getattr(self, f.name) != f.default for f in fields(self) if f.name in _EFFECT_FIELDS)

    @property
    def lock_name(self) -> str:
        return {0: "", 1: "latch bolt locked", 2: "deadbolt"}[int(self.lock_type)]

    @property
    def latch_release(self) -> float:
        """Handle angle [rad] (push bar: depression [m]) past which the latch lets go."""
        return self.latch_release_fraction * self.handle_travel

    def to_json(self) -> dict:
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, data: dict) -> "DoorDynamics":
        try:  # the standard profile's fields may be missing (records from before them): off
            return cls(**{k: float(data[k]) for k in cls.__dataclass_fields__ if k not in _EFFECT_FIELDS or k in data})
        except KeyError as exc:
            raise ValueError(f"dynamics: missing field {exc.args[0]!r}") from None


_EFFECT_FIELDS = frozenset(f.name for f in fields(DoorDynamics) if f.default is not MISSING)


def resisting_moment_nm(dyn: DoorDynamics, phi_rad):
    """Dry moment [N·m] resisting the leaf's motion at ``phi_rad`` [rad] (scalar or array), not
    counting the closer's own loss: hinge friction, the seal's drag, the rub."""
    phi = np.asarray(phi_rad, dtype=float)
    seal = dyn.seal_moment_nm * np.clip(1.0 - phi / dyn.seal_extent_rad, 0.0, 1.0) if dyn.seal_extent_rad > 0 else 0.0 * phi
    rub = np.where(phi <= dyn.rub_extent_rad, dyn.rub_moment_nm, 0.0) if dyn.rub_extent_rad > 0 else 0.0 * phi
    return dyn.hinge_friction_nm + seal + rub


def closer_spring_and_loss_nm(dyn: DoorDynamics, phi_rad):
    """(spring, loss) [N·m] of the EN 1154 closer at ``phi_rad``: the closing moment it delivers is
    spring − loss, the opening moment it asks spring + loss, their ratio its efficiency."""
    if dyn.closer_size <= 0:
        z = 0.0 * np.asarray(phi_rad, dtype=float)
        return z, z
    m_close = closer_closing_moment_nm(phi_rad, dyn.closer_moment_closed_nm, dyn.closer_moment_90_nm)
    m_open = m_close / dyn.closer_efficiency
    return 0.5 * (m_open + m_close), 0.5 * (m_open - m_close)


def _opening_moment_nm(dyn: DoorDynamics, phi_rad):
    """The moment [N·m] that opens the leaf slowly (no damping) through ``phi_rad``."""
    phi = np.asarray(phi_rad, dtype=float)
    spring, loss = closer_spring_and_loss_nm(dyn, phi)
    gentle = np.where(dyn.closer_preload_nm > 0, dyn.closer_preload_nm + dyn.closer_stiffness_nm_per_rad * phi, 0.0)
    return spring + loss + gentle + resisting_moment_nm(dyn, phi)


def force_to_open_n(dyn: DoorDynamics, handle: HandleSpec, up_to_rad: float = float(np.pi / 2.0)) -> float:
    """The force [N] a person would need at ``handle`` to swing the unlatched leaf slowly open to
    ``up_to_rad``: the largest quasi-static opening moment (closer, seal, rub, hinge friction) over
    the handle's distance from the hinge. inf for a locked door."""
    if dyn.locked:
        return float("inf")
    arm = float(np.hypot(*np.asarray(handle.X_DH, dtype=float)[:2, 3]))
    phi = np.linspace(0.0, min(up_to_rad, dyn.open_stop_rad), 91)
    return float(np.max(_opening_moment_nm(dyn, phi)) / max(arm, 1e-3))


def handle_release_force_n(dyn: DoorDynamics, handle: HandleSpec) -> float:
    """The force [N] at the grip that frees the latch of a resting leaf: a lever's spring torque at
    the release angle over its grip arm (half its length), a knob's over its radius, a push bar's
    spring at its release depth, a pull bar's catch. inf for a locked door."""
    if dyn.locked:
        return float("inf")
    if handle.type == "pull_bar":
        return float(dyn.catch_force_n)
    spring = dyn.handle_spring_preload + dyn.handle_spring_stiffness * dyn.latch_release
    if handle.type == "push_bar":
        return float(spring)
    arm = 0.5 * (handle.length or 0.1) if handle.type == "lever" else (handle.radius or 0.03)
    return float(spring / max(arm, 1e-3))


def _check_dynamics(d: DoorDynamics) -> None:
    """ValueError naming the field when ``d`` is not a door that can exist."""
    def need(ok: bool, name: str, why: str) -> None:
        if not ok:
            raise ValueError(f"dynamics.{name}: {why} (got {getattr(d, name)!r})")

    need(d.leaf_mass_kg > 0, "leaf_mass_kg", "must be > 0")
    for name in ("hinge_damping_nms", "hinge_friction_nm", "closer_preload_nm", "closer_stiffness_nm_per_rad",
                 "handle_travel", "handle_spring_preload", "handle_spring_stiffness", "catch_force_n",
                 "closer_moment_closed_nm", "closer_moment_90_nm", "closer_damping_open_nms",
                 "closer_damping_close_nms", "latch_zone_rad", "latch_zone_damping_nms", "backcheck_from_rad",
                 "backcheck_damping_nms", "bolt_friction", "bolt_lever_m", "strike_hold_rad", "seal_moment_nm",
                 "seal_extent_rad", "rub_moment_nm", "rub_extent_rad"):
        need(np.isfinite(getattr(d, name)) and getattr(d, name) >= 0, name, "must be finite and >= 0")
    need(0 < d.latch_release_fraction <= 1, "latch_release_fraction", "must be in (0, 1]")
    need(d.open_stop_rad > 0, "open_stop_rad", "must be > 0")
    need(d.closer_size in (0, 1, 2, 3, 4, 5, 6), "closer_size", "must be an EN 1154 size 1-6, or 0 for none")
    need(d.locked in (0, 1), "locked", "must be 0 or 1")
    need(d.lock_type in (0, 1, 2), "lock_type", "must be 0 (none), 1 (latch bolt) or 2 (deadbolt)")
    need(not d.locked or d.lock_type != 0, "lock_type", "a locked door needs a lock type (1 latch bolt, 2 deadbolt)")
    need(d.locked or d.lock_type == 0, "lock_type", "a lock type on a door that is not locked")
    need(d.seal_moment_nm == 0 or d.seal_extent_rad > 0, "seal_extent_rad", "a seal needs an extent > 0")
    need(d.rub_moment_nm == 0 or d.rub_extent_rad > 0, "rub_extent_rad", "a rub needs an extent > 0")
    if d.closer_size > 0:
        need(d.closer_preload_nm == 0, "closer_preload_nm", "a door has one closer: the EN 1154 one or this, not both")
        need(d.closer_moment_closed_nm > 0 and d.closer_moment_90_nm > 0, "closer_moment_90_nm",
             "an EN 1154 closer needs closing moments > 0")
        need(0 < d.closer_efficiency <= 1, "closer_efficiency", "must be in (0, 1]")
        phi = np.linspace(0.0, d.open_stop_rad, 60)
        short = closer_closing_moment_nm(phi, d.closer_moment_closed_nm, d.closer_moment_90_nm) - resisting_moment_nm(d, phi)
        if np.any(short <= 0):
            k = int(np.argmin(short))
            raise ValueError(f"dynamics.closer_moment_90_nm: the closer cannot close its leaf: at "
                             f"{np.rad2deg(phi[k]):.0f}° it gives {short[k] + float(resisting_moment_nm(d, phi[k])):.1f} "
                             f"N·m against {float(resisting_moment_nm(d, phi[k])):.1f} N·m of hinge friction, seal and rub")
    elif d.closer_preload_nm > 0:
        need(d.closer_preload_nm > d.hinge_friction_nm, "closer_preload_nm",
             f"the closer cannot close its leaf against hinge friction {d.hinge_friction_nm:.2f} N·m")


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(lo_hi[0], lo_hi[1]))


def _handle_springs(handle_type: str, ranges: DynamicsRanges, rng: np.random.Generator) -> tuple[float, float, float]:
    """(travel, preload, stiffness) of the handle's return spring; the pull bar has none."""
    if handle_type == "flush":
        raise ValueError("handle_type: 'flush' has no dynamics model (a handle in the leaf plane is neither turned "
                         "nor pressed, and the planner does not open it)")
    if handle_type == "pull_bar":
        return 0.0, 0.0, 0.0
    travel, preload = {"lever": (ranges.lever_travel_rad, ranges.lever_spring_nm),
                       "knob": (ranges.knob_travel_rad, ranges.knob_spring_nm),
                       "push_bar": (ranges.push_bar_travel_m, ranges.push_bar_spring_n)}[handle_type]
    t, p = _u(rng, travel), _u(rng, preload)
    return t, p, p * (_u(rng, ranges.handle_spring_rise) - 1.0) / t


def sample_door_dynamics(rng: np.random.Generator, door: DoorSpec, handle_type: str,
                         ranges: DynamicsRanges = DynamicsRanges()) -> DoorDynamics:
    """Draw one door's dynamics for a leaf of ``door``'s size with a ``handle_type`` handle."""
    if ranges.profile == "standard":
        return _sample_standard(rng, door, handle_type, ranges)
    volume = door.width * door.height * door.thickness
    mass = float(np.clip(_u(rng, ranges.leaf_density_kg_m3) * volume, *ranges.leaf_mass_kg))
    has_closer = bool(rng.random() < ranges.closer_probability)
    preload = _u(rng, ranges.closer_preload_nm)
    rise = _u(rng, ranges.closer_rise)
    travel, spring, stiffness = _handle_springs(handle_type, ranges, rng)
    return DoorDynamics(
        leaf_mass_kg=mass, hinge_damping_nms=_u(rng, ranges.hinge_damping_nms),
        hinge_friction_nm=_u(rng, ranges.hinge_friction_nm),
        closer_preload_nm=preload if has_closer else 0.0,
        closer_stiffness_nm_per_rad=preload * (rise - 1.0) / (np.pi / 2.0) if has_closer else 0.0,
        latch_release_fraction=_u(rng, ranges.latch_release_fraction), handle_travel=travel,
        handle_spring_preload=spring, handle_spring_stiffness=stiffness,
        catch_force_n=_u(rng, ranges.catch_force_n), open_stop_rad=_u(rng, ranges.open_stop_rad))


def _sample_standard(rng: np.random.Generator, door: DoorSpec, handle_type: str,
                     r: DynamicsRanges) -> DoorDynamics:
    """The standard profile's draw (its own sequence of draws: the gentle one is untouched)."""
    volume = door.width * door.height * door.thickness
    mass = float(np.clip(_u(rng, r.leaf_density_kg_m3) * volume, *r.leaf_mass_kg))
    travel, spring, stiffness = _handle_springs(handle_type, r, rng)
    release_fraction = _u(rng, r.latch_release_fraction)
    if handle_type == "push_bar":  # the spring is what sets the bar's release force
        rise = 1.0 + stiffness * travel / spring
        spring = _u(rng, r.push_bar_release_n) / (1.0 + (rise - 1.0) * release_fraction)
        stiffness = spring * (rise - 1.0) / travel
    hinge_friction = _u(rng, r.hinge_friction_nm)
    seal = (_u(rng, r.seal_moment_nm), _u(rng, r.seal_extent_rad)) if rng.random() < r.seal_probability else (0.0, 0.0)
    rub = (_u(rng, r.rub_moment_nm), _u(rng, r.rub_extent_rad)) if rng.random() < r.rub_probability else (0.0, 0.0)
    closer = dict()
    if rng.random() < r.closer_probability:
        size = min(6, en1154_size(door.width, mass) + int(rng.random() < r.closer_size_up_probability))
        row = EN1154_SIZES[size - 1]
        m0 = row.min_closing_0_nm * _u(rng, r.closer_adjust)
        m90 = row.min_closing_90_nm * _u(rng, r.closer_adjust)
        # an installer turns the spring up until the leaf closes against its friction, seal and rub
        resist = hinge_friction + seal[0] + rub[0]
        m90 = max(m90, 1.2 * resist)
        m0 = max(m0, m90)
        lo = max(row.min_efficiency, m0 / row.max_opening_nm)  # the size's opening-moment cap
        efficiency = _u(rng, (min(lo, r.closer_efficiency_max), r.closer_efficiency_max)) if lo < 1 else 1.0
        # quasi-static closing at rate M(φ)/c: 90° to 0 in t takes c = t (M0 − M90) / ((π/2) ln(M0/M90))
        t_close = _u(rng, r.closer_closing_time_s)
        c_close = t_close * (m0 / (np.pi / 2.0) if np.isclose(m0, m90) else (m0 - m90) / ((np.pi / 2.0) * np.log(m0 / m90)))
        closer = dict(closer_size=float(size), closer_moment_closed_nm=m0, closer_moment_90_nm=m90,
                      closer_efficiency=efficiency, closer_damping_close_nms=float(c_close),
                      closer_damping_open_nms=float(c_close * _u(rng, r.closer_open_damping_share)),
                      latch_zone_rad=_u(rng, r.latch_zone_rad),
                      latch_zone_damping_nms=float(c_close * _u(rng, r.latch_zone_damping_share)),
                      backcheck_from_rad=_u(rng, r.backcheck_from_rad),
                      backcheck_damping_nms=_u(rng, r.backcheck_damping_nms))
    locked = rng.random() < r.locked_probability
    lock_type = (2.0 if handle_type == "pull_bar" or rng.random() < 0.5 else 1.0) if locked else 0.0
    bolt_lever = 0.0 if handle_type == "pull_bar" else _u(rng, r.push_bar_bolt_lever if handle_type == "push_bar"
                                                          else r.bolt_lever_m)
    return DoorDynamics(
        leaf_mass_kg=mass, hinge_damping_nms=_u(rng, r.hinge_damping_nms), hinge_friction_nm=hinge_friction,
        closer_preload_nm=0.0, closer_stiffness_nm_per_rad=0.0, latch_release_fraction=release_fraction,
        handle_travel=travel, handle_spring_preload=spring, handle_spring_stiffness=stiffness,
        catch_force_n=_u(rng, r.catch_force_n), open_stop_rad=_u(rng, r.open_stop_rad), **closer,
        bolt_friction=_u(rng, r.bolt_friction), bolt_lever_m=bolt_lever, strike_hold_rad=_u(rng, r.strike_hold_rad),
        locked=float(locked), lock_type=lock_type, seal_moment_nm=seal[0], seal_extent_rad=seal[1],
        rub_moment_nm=rub[0], rub_extent_rad=rub[1])


def nominal_door_dynamics(door: DoorSpec, handle_type: str) -> DoorDynamics:
    """Mid-range dynamics (no closer): the door a user gets when nothing is drawn."""
    r = DynamicsRanges()
    mid = lambda lo_hi: 0.5 * (lo_hi[0] + lo_hi[1])  # noqa: E731
    travel = {"lever": mid(r.lever_travel_rad), "knob": mid(r.knob_travel_rad),
              "push_bar": mid(r.push_bar_travel_m)}.get(handle_type, 0.0)
    spring = {"lever": mid(r.lever_spring_nm), "knob": mid(r.knob_spring_nm),
              "push_bar": mid(r.push_bar_spring_n)}.get(handle_type, 0.0)
    volume = door.width * door.height * door.thickness
    return DoorDynamics(
        leaf_mass_kg=float(np.clip(mid(r.leaf_density_kg_m3) * volume, *r.leaf_mass_kg)),
        hinge_damping_nms=mid(r.hinge_damping_nms), hinge_friction_nm=mid(r.hinge_friction_nm),
        closer_preload_nm=0.0, closer_stiffness_nm_per_rad=0.0, latch_release_fraction=mid(r.latch_release_fraction),
        handle_travel=travel, handle_spring_preload=spring,
        handle_spring_stiffness=spring * (mid(r.handle_spring_rise) - 1.0) / travel if travel else 0.0,
        catch_force_n=mid(r.catch_force_n), open_stop_rad=mid(r.open_stop_rad))
