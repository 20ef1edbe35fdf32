"""Table 1 of Inujima et al. (2014) as a validated, frozen parameter object.

Field names keep the paper's symbols so that code can be read against the equations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from functools import lru_cache
from typing import Union

import numpy as np

from .validation import check_real, is_real

Weight = Union[float, tuple[float, ...]]

#: Default `Iref3` spacing for robots other than robot 0 ([resolved] in docs/model.md for N != 3).
IREF3_OTHERS = 0.04
#: Readings of Eq. 15's distances: the default centre distances, or the gaps between surfaces.
I1_DISTANCES = ("centre", "surface")


def _as_weight(name: str, value: object) -> Weight:
    """A scalar or a per-robot sequence of non-negative finite floats (hashable)."""
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"Params.{name} must be a number or a sequence of numbers, got {value!r}")
    if is_real(value):
        items: tuple[float, ...] = (float(value),)
        scalar = True
    elif isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, str):
        try:
            items = tuple(float(v) for v in np.asarray(value, dtype=float).ravel())
        except (TypeError, ValueError):
            raise ValueError(f"Params.{name} must contain numbers, got {value!r}") from None
        if len(items) == 0:
            raise ValueError(f"Params.{name} must not be empty")
        scalar = False
    else:
        raise ValueError(f"Params.{name} must be a number or a sequence of numbers, got {value!r}")
    for v in items:
        if not math.isfinite(v) or v < 0:
            raise ValueError(f"Params.{name} must be finite and >= 0, got {value!r}")
    return items[0] if scalar else items


@dataclass(frozen=True)
class Params:
    """Model parameters; defaults are the paper's Table 1.

    Attributes:
        vg: Target speed along its route [m/s] (> 0).
        vmax: Maximum translational speed of a tracking robot [m/s] (> 0), Eq. 8.
        Dr: Radius of every robot and of the target [m] (> 0).
        kf: Feed-forward gain on the estimated target speed in Eq. 9 (>= 0).
        kp: Proportional gain on the distance to the predicted target in Eq. 9 (>= 0).
        km: Distance normalisation, in multiples of `Dr`, in Eq. 9 (> 0).
        T0: Computation delay [s]: a command computed at t_n acts from t_n + T0 (0 <= T0 < dt).
        dt: Control period [s] (> 0).
        K1: Weight of the collision term I1 (Eq. 15); scalar or one value per robot (>= 0).
        K2: Weight of the team-cohesion term I2 (Eq. 16); scalar or per robot (>= 0).
        K3: Weight of the target-following term I3 (Eq. 17); scalar or per robot (>= 0).
        K4: Weight of the formation term I4 (Eq. 18); scalar or per robot (>= 0).
        Ith: Switching threshold on the team's maximum cost I_MAX (Sec. 3.3); the
            switching controller's default threshold.
        Iref3: Desired team-centre-to-target distance per robot [m] (Eq. 17); `None` means
            the paper's (0, 0.04, 0.04) generalised to `[0] + [0.04] * (N - 1)`.
        obstacle_radius: Radius of the static obstacles [m] (> 0); [resolved] 0.10 m.
        I1_distance: what Eq. 15's distances measure: "centre" ([resolved], docs/model.md: centre to
            centre) or "surface" (the other reading: the gap between the discs' surfaces).
    """

    vg: float = 0.017
    vmax: float = 0.023
    Dr: float = 0.09
    kf: float = 0.3
    kp: float = 0.8
    km: float = 10.0
    T0: float = 0.05
    dt: float = 0.1
    K1: Weight = 1.8
    K2: Weight = 7.0
    K3: Weight = 11.0
    K4: Weight = 2.0
    Ith: float = 7.96
    Iref3: tuple[float, ...] | None = None
    obstacle_radius: float = 0.10
    I1_distance: str = "centre"

    def __post_init__(self) -> None:
        positive = {"vg", "vmax", "Dr", "km", "dt", "obstacle_radius"}
        non_negative = {"kf", "kp", "T0"}
        for f in fields(self):
            name, value = f.name, getattr(self, f.name)
            if name in ("K1", "K2", "K3", "K4"):
                object.__setattr__(self, name, _as_weight(name, value))
                continue
            if name == "Iref3":
                if value is not None:
                    object.__setattr__(self, name, _as_iref3(value))
                continue
            if name == "I1_distance":
                if value not in I1_DISTANCES:
                    raise ValueError(f"Params.I1_distance must be one of {list(I1_DISTANCES)}, got {value!r}")
                continue
            value = check_real(
                f"Params.{name}", value,
                gt=0 if name in positive else None, ge=0 if name in non_negative else None,
            )
            object.__setattr__(self, name, value)
        if not self.T0 < self.dt:
            raise ValueError(
                f"Params.T0 must satisfy 0 <= T0 < dt (dt={self.dt!r}), got {self.T0!r}"
            )

    def weights(self, n_robots: int) -> np.ndarray:
        """Cost weights as a read-only array of shape (N, 4): columns K1..K4 of Eq. 14."""
        return _weights(self, n_robots)

    def _weights(self, n_robots: int) -> np.ndarray:
        cols = []
        for name in ("K1", "K2", "K3", "K4"):
            w = getattr(self, name)
            if isinstance(w, tuple):
                if len(w) != n_robots:
                    raise ValueError(
                        f"Params.{name} has {len(w)} per-robot values, expected {n_robots} "
                        f"(one per robot) or a scalar"
                    )
                cols.append(np.asarray(w, dtype=float))
            else:
                cols.append(np.full(n_robots, w, dtype=float))
        table = np.stack(cols, axis=1)
        table.flags.writeable = False
        return table

    def iref3(self, n_robots: int) -> np.ndarray:
        """Desired centre-to-target distances `Iref3_i`, shape (N,) [m]."""
        if self.Iref3 is None:
            return np.array([0.0] + [IREF3_OTHERS] * (n_robots - 1), dtype=float)
        if len(self.Iref3) != n_robots:
            raise ValueError(
                f"Params.Iref3 has {len(self.Iref3)} values, expected {n_robots} (one per robot)"
            )
        return np.asarray(self.Iref3, dtype=float)

    def check_robots(self, n_robots: int) -> None:
        """Raise `ValueError` if per-robot fields do not fit `n_robots` robots."""
        self.weights(n_robots)
        self.iref3(n_robots)


@lru_cache(maxsize=64)
def _weights(params: Params, n_robots: int) -> np.ndarray:
    return params._weights(n_robots)  # cached: the weights are read at every step


def _as_iref3(value: object) -> tuple[float, ...]:
    try:
        items = tuple(float(v) for v in np.asarray(value, dtype=float).ravel())
    except (TypeError, ValueError):
        raise ValueError(f"Params.Iref3 must be a sequence of numbers, got {value!r}") from None
    if not items or not all(math.isfinite(v) and v >= 0 for v in items):
        raise ValueError(f"Params.Iref3 must be a non-empty sequence of finite values >= 0, got {value!r}")
    return items
