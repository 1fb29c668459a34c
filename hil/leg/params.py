"""Every parameter of the leg, its HDUs, the oil and the losses: the one place each fact lives.

Values are SI. Tags follow docs/model.md: [P] printed in the paper, [D] decoded, [C] corrected misprint,
[A] assumption. Everything is frozen; build a variant with ``dataclasses.replace``.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

DEG = math.pi / 180.0
GRAVITY = 9.81  # m/s²


@dataclass(frozen=True)
class Geometry:
    """Table 1 decoded [D]: link lengths and HDU pin levers (m), mounting angles (rad)."""

    l1: float = 0.300  # OG, thigh
    l2: float = 0.310  # GH, shank
    l3: float = 0.359  # HI, foot link
    OA: float = 0.085
    OB: float = 0.245
    GC: float = 0.249
    GD: float = 0.044
    HE: float = 0.248
    HF: float = 0.046
    HGD: float = 1.0 * DEG
    BOG: float = 12.0 * DEG
    OGC: float = 13.5 * DEG
    GHE: float = 13.0 * DEG
    IHF: float = 37.35 * DEG
    beta: float = 65.0 * DEG

    @property
    def links(self) -> tuple[float, float, float]:
        return (self.l1, self.l2, self.l3)

    @property
    def levers(self) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        """(a_i, b_i) of the law of cosines of each HDU triangle (hip, knee, ankle)."""
        return ((self.OA, self.OB), (self.GC, self.GD), (self.HE, self.HF))

    @property
    def kappa(self) -> tuple[float, float, float]:
        """Included angle at the joint is φ_i = κ_i + σ_i·θ_i (docs/model.md §1.2)."""
        return (self.beta - self.BOG, math.pi + self.HGD - self.OGC, math.pi - self.IHF - self.GHE)

    @property
    def sigma(self) -> tuple[float, float, float]:
        return (-1.0, 1.0, -1.0)


@dataclass(frozen=True)
class Limits:
    """Table 2, enforced in HDU space [R]. Joint limits are the images of the stroke ends."""

    L0: float = 0.212  # retracted pin-to-pin length [D]
    stroke: float = 0.070  # [D]/[P] Table 6 L
    v_max: float = 0.1  # m/s [P]
    a_max: float = 0.5  # m/s² [P]
    # hip lower limit −54.139° is the corrected misprint of −54.439° [C]
    theta_min: tuple[float, float, float] = (-54.139 * DEG, -137.587 * DEG, -4.5412 * DEG)
    theta_max: tuple[float, float, float] = (-4.618 * DEG, -32.156 * DEG, 94.5897 * DEG)

    @property
    def s_min(self) -> float:
        return self.L0

    @property
    def s_max(self) -> float:
        return self.L0 + self.stroke


@dataclass(frozen=True)
class LuGre:
    """Table 4 LuGre friction parameters of one HDU."""

    v_s: float  # Stribeck velocity, m/s
    F_c: float  # Coulomb force, N
    F_s: float  # static force, N
    sigma0: float  # bristle stiffness, N/m
    sigma1: float  # bristle damping, N·s/m
    sigma2: float  # viscous coefficient, N·s/m


# As printed [P]: friction ≈ 0 because σ0 is tiny (docs/model.md §1.5). Kept for reproduction.
LUGRE_PRINTED = LuGre(v_s=0.0103, F_c=2.444, F_s=0.5991, sigma0=0.4766, sigma1=0.2701, sigma2=0.0049)
# Plausible set [A], used for the main results; viscous friction is carried by B_p instead of σ2.
LUGRE_PLAUSIBLE = LuGre(v_s=0.0103, F_c=40.0, F_s=60.0, sigma0=1.0e6, sigma1=1.0e3, sigma2=0.0)


@dataclass(frozen=True)
class Hdu:
    """Table 6 [P] plus the valve assumptions of §1.7 [A] for one servo-valve-controlled cylinder."""

    K_xv: float = 4.5e-4  # m/V servo-valve gain
    C_ip: float = 2.38e-13  # m³/(s·Pa) internal leakage
    C_ep: float = 0.0  # external leakage
    A1: float = 5.97e-4  # m² cap side
    A2: float = 3.97e-4  # m² rod side
    V_g1: float = 6.2e-7  # m³ dead volume, chamber 1 line
    V_g2: float = 8.6e-7  # m³ dead volume, chamber 2 line
    m_t: float = 1.1315  # kg piston + rod
    beta_e: float = 8.0e8  # Pa bulk modulus
    K: float = 0.0  # N/m load stiffness
    B_p: float = 2000.0  # N·s/m viscous damping
    p_s: float = 1.0e7  # Pa supply
    p_0: float = 0.5e6  # Pa return; printed 0.5e7 [C]
    u_max: float = 10.0  # V valve command range [A]
    C_q: float = 0.61  # discharge coefficient [A]
    throttle_index: float = 0.5  # m of Eq. 36 [A]
    A0: float = 3.05e-6  # m² fixed throttle area per metering edge [A]
    valve_bandwidth: float = 2.0 * math.pi * 100.0  # rad/s, optional first-order spool lag [A]
    V_d1: float = 0.0  # m³ extra dead volume, chamber 1 (docs/model.md §4.2, default 0) [A]
    V_d2: float = 0.0  # m³ extra dead volume, chamber 2 [A]
    k_stop: float = 1.0e8  # N/m end-stop stiffness outside [0, L] (docs/model.md §4.2) [A]
    c_stop: float = 1.0e5  # N·s/m end-stop damping outside [0, L] [A]
    p_max: float = 1.2e7  # Pa ceiling of the simulated chamber pressures (no relief/cavitation model) [A]

    @property
    def area_gradient(self) -> float:
        """w = A0/(K_xv·u_max): full command opens the rated area A0."""
        return self.A0 / (self.K_xv * self.u_max)


@dataclass(frozen=True)
class Pipe:
    """A pipe segment of a flow path: Eq. 37 local and Eq. 38 along-path losses, laminar λ = C/Re."""

    d: float  # m inner diameter
    length: float  # m
    zeta: float  # local loss coefficient
    lam_C: float  # λ = lam_C/Re (Table 3)

    @property
    def area(self) -> float:
        return math.pi * self.d**2 / 4.0


@dataclass(frozen=True)
class Oil:
    """ISO VG46 mineral oil at 40 °C [A]."""

    rho: float = 870.0  # kg/m³
    nu: float = 46e-6  # m²/s

    @property
    def mu(self) -> float:
        return self.rho * self.nu


@dataclass(frozen=True)
class Lines:
    """Hoses and passages of each HDU [A] (docs/model.md §1.7)."""

    hose: Pipe = Pipe(d=0.006, length=2.0, zeta=3.0, lam_C=108.0)  # supply and return hose each
    # valve↔chamber passages in the HDU block; lengths follow from V_g1, V_g2 over a Ø4 mm bore
    passage1: Pipe = Pipe(d=0.004, length=6.2e-7 / (math.pi * 0.004**2 / 4.0), zeta=1.5, lam_C=75.0)
    passage2: Pipe = Pipe(d=0.004, length=8.6e-7 / (math.pi * 0.004**2 / 4.0), zeta=1.5, lam_C=75.0)


@dataclass(frozen=True)
class Masses:
    """Link masses and mass distribution [A] (docs/model.md §4.4): hip carries the largest swing load."""

    m: tuple[float, float, float] = (5.0, 2.0, 0.6)  # kg
    c: tuple[float, float, float] = (0.5, 0.3, 0.3)  # COM as fraction of link length from the proximal joint


@dataclass(frozen=True)
class Leg:
    """The whole rig: what every part of the code takes when it needs a parameter."""

    geometry: Geometry = field(default_factory=Geometry)
    limits: Limits = field(default_factory=Limits)
    hdu: Hdu = field(default_factory=Hdu)
    friction: LuGre = LUGRE_PLAUSIBLE
    oil: Oil = field(default_factory=Oil)
    lines: Lines = field(default_factory=Lines)
    masses: Masses = field(default_factory=Masses)

    def digest(self) -> str:
        """Short hash of every parameter: provenance for labels, models and logs."""
        blob = json.dumps(asdict(self), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


LEG = Leg()
