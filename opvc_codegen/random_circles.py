"""Seeded random vertical circles for the Panda: a test-data generator of scenarios.

Each circle lies in a vertical plane through the base's z axis, turned by the plane angle ψ about
z (ψ = 0: the x-z plane of ``examples/vertical_circle.toml``). With e_ψ = (cos ψ, sin ψ, 0), the
centre at horizontal distance ρ from the base and height h, radius r:

    p(s) = (ρ e_ψ + h e_z) + r (sin 2πs · e_ψ + cos 2πs · e_z),   s ∈ [0, 1]

(the example's circle at ψ = 0: start at the top, outwards first), tool pointing down, true
masses ×1.1, Table I's cylindrical limits, the example's grid (500 TOPP intervals, 1001 IK points).

The distribution (independent, uniform; ``numpy.random.default_rng(seed)``, drawn in this order
per circle, then rounded to 0.1 mm and 0.1°):

    ρ ~ U[0.45, 0.60] m,  h ~ U[0.25, 0.40] m,  r ~ U[0.08, 0.15] m,  ψ ~ U[-60°, 60°]

so the tip stays between 0.30 and 0.75 m from the base axis and between 0.10 and 0.55 m high,
around the example's circle (0.40-0.70 m, 0.15-0.45 m). Why these bounds (measured with seed 0):
higher tops (h + r up to 0.60 m) made 3 of 10 draws unreachable for the IK with the tool down, and
a reach beyond ~0.76 m made gravity alone exceed joint 2's limit on the heavier robot; with these
bounds the first 30 draws are all reachable and all have a true-model profile. Every draw is
returned, in draw order: none is dropped or replaced, so a draw the robot cannot follow is
reported as such by whoever runs it (``opvc circles``: ``unreachable``), never hidden.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .scenario_params import Scenario

#: (low, high) of each drawn quantity: ρ and h of the centre (m), the radius r (m), ψ (degrees).
CENTRE_DISTANCE_M = (0.45, 0.60)
CENTRE_HEIGHT_M = (0.25, 0.40)
RADIUS_M = (0.08, 0.15)
PLANE_ANGLE_DEG = (-60.0, 60.0)
MASS_SCALE = 1.1
#: The distribution as data (results.json of ``opvc circles``).
DISTRIBUTION = {"rho_m": CENTRE_DISTANCE_M, "h_m": CENTRE_HEIGHT_M, "r_m": RADIUS_M,
                "psi_deg": PLANE_ANGLE_DEG, "mass_scale": MASS_SCALE}


@dataclass(frozen=True)
class VerticalCircle:
    """One drawn circle: ``index`` in draw order, the centre's distance ``rho`` and height ``h``
    (m), the radius ``r`` (m), the plane angle ``psi_deg`` about z."""

    index: int
    rho: float
    h: float
    r: float
    psi_deg: float

    @property
    def name(self) -> str:
        return f"circle_{self.index:02d}"

    @property
    def centre(self) -> tuple[float, float, float]:
        psi = math.radians(self.psi_deg)
        return (round(self.rho * math.cos(psi), 4), round(self.rho * math.sin(psi), 4), self.h)

    def toml(self) -> str:
        """The scenario as TOML text (like ``examples/vertical_circle.toml``)."""
        psi = math.radians(self.psi_deg)
        cx, cy, cz = self.centre
        ex, ey = self.r * math.cos(psi), self.r * math.sin(psi)
        return (
            f'[scenario]\nname = "{self.name}"\n'
            f'description = "Vertical circle, radius {self.r} m, centre ({cx}, {cy}, {cz}) m, '
            f'plane turned {self.psi_deg} deg about z"\n\n'
            '[robot]\ntorque_limits = "cylindrical"\n\n'
            f'[path]\nx = "{cx!r} + {ex!r}*sin(2*pi*s)"\ny = "{cy!r} + {ey!r}*sin(2*pi*s)"\n'
            f'z = "{cz!r} + {self.r!r}*cos(2*pi*s)"\n\n'
            f"[true_model]\nmass_scale = {MASS_SCALE}\n\n"
            "[grid]\ntopp_intervals = 500\nik_points = 1001\n"
        )

    def scenario(self) -> Scenario:
        """The validated :class:`~opvc_codegen.scenario.Scenario` of :meth:`toml`."""
        from .scenario import parse_scenario

        return parse_scenario(self.toml(), origin=self.name)


def random_vertical_circles(n: int = 10, seed: int = 0) -> list[VerticalCircle]:
    """``n`` circles drawn from the module's distribution with ``default_rng(seed)``: the same
    seed gives the same circles, and the first k of n are the circles of ``n = k``."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        rho, h, r, psi = (rng.uniform(*lim) for lim in (CENTRE_DISTANCE_M, CENTRE_HEIGHT_M, RADIUS_M,
                                                        PLANE_ANGLE_DEG))
        out.append(VerticalCircle(i, round(float(rho), 4), round(float(h), 4), round(float(r), 4),
                                  round(float(psi), 1)))
    return out
