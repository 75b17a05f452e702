"""EN 1154 door-closer power sizes and the moment a closer of a given size gives.

The table is EN 1154:1996 (+A1:2002) Table 1 as it is commonly reproduced in closer makers'
catalogues (sizes by leaf width and mass, the minimum closing moment between 0° and 4° and between
88° and 92°, the maximum opening moment between 0° and 60°, the minimum efficiency). Sizes 1–6 are
used here (7 is for leaves over 1.4 m / 120 kg, which the door specs do not have).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CloserSize", "EN1154_SIZES", "en1154_size", "closer_closing_moment_nm"]


@dataclass(frozen=True)
class CloserSize:
    """One EN 1154 size: max_width_m [m] and max_mass_kg [kg] of the leaf it is recommended for;
    min_closing_0_nm: minimum closing moment at 0–4° [N·m]; min_closing_90_nm: at 88–92° [N·m];
    max_opening_nm: maximum opening moment at 0–60° [N·m]; min_efficiency: closing over opening
    moment [1]."""

    size: int
    max_width_m: float
    max_mass_kg: float
    min_closing_0_nm: float
    min_closing_90_nm: float
    max_opening_nm: float
    min_efficiency: float


EN1154_SIZES: tuple[CloserSize, ...] = (
    CloserSize(1, 0.75, 20.0, 9.0, 3.0, 20.0, 0.50),
    CloserSize(2, 0.85, 40.0, 13.0, 4.0, 26.0, 0.50),
    CloserSize(3, 0.95, 60.0, 18.0, 6.0, 36.0, 0.55),
    CloserSize(4, 1.10, 80.0, 26.0, 9.0, 47.0, 0.60),
    CloserSize(5, 1.25, 100.0, 37.0, 12.5, 62.0, 0.65),
    CloserSize(6, 1.40, 120.0, 54.0, 18.0, 83.0, 0.65),
)


def en1154_size(width_m: float, mass_kg: float) -> int:
    """The smallest EN 1154 size (1–6) recommended for a leaf of ``width_m`` [m] and ``mass_kg``
    [kg]: the larger of the size its width and the size its mass ask for."""
    if width_m <= 0 or mass_kg <= 0:
        raise ValueError(f"leaf: width and mass must be > 0, got {width_m} m, {mass_kg} kg")
    by_width = next((s.size for s in EN1154_SIZES if width_m <= s.max_width_m), 6)
    by_mass = next((s.size for s in EN1154_SIZES if mass_kg <= s.max_mass_kg), 6)
    return max(by_width, by_mass)


def closer_closing_moment_nm(phi_rad, moment_closed_nm: float, moment_90_nm: float):
    """The closer's closing moment [N·m] at leaf angle ``phi_rad`` [rad] (scalar or array): linear
    from its value at the closed leaf to its value at 90° (a spring wound further, acting on a
    shrinking arm: EN 1154 closers give most near closed), held at the 90° value beyond."""
    m = moment_closed_nm + (moment_90_nm - moment_closed_nm) * np.asarray(phi_rad) / (np.pi / 2.0)
    return np.maximum(m, min(moment_closed_nm, moment_90_nm))
