"""One validated configuration object for the simulator, and its two profiles.

Units are SI. The material is the official ToolGen release's dough mapped to SI: its unit-cube world is
taken as 0.5 m across (so its 0.2-unit dough is 10 cm), and its time is stretched so that gravity is the
real 9.81 m/s^2 instead of the release's 30x gravity. Every dimensionless group of the release is kept:
stiffness against self-weight, yield against stiffness, the sound-speed CFL number and the tool speed
against the sound speed (the quasi-static regime). The release's substep dt of 5e-5 (its time unit)
becomes 2.77e-4 s, one env step (39 substeps) lasts 10.8 ms of simulated time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from toolgen_common.validation import ConfigError, check_choice, check_instance, check_range

PROFILES = ("cpu", "paper")
SVD_METHODS = ("warm_jacobi", "jacobi", "sifakis")
# Plan execution: bounded simulator steps per waypoint (the public release tracks each waypoint with up to 5).
DEFAULT_STEPS_PER_WAYPOINT = 5


class SimConfigError(ConfigError):
    """A simulator configuration is inconsistent or physically unstable."""


@dataclass(frozen=True)
class MaterialConfig:
    """Elastoplastic dough: fixed-corotated elasticity with von Mises plasticity in log-strain space."""

    youngs_modulus_pa: float = 8.0e4  # stiffness
    poisson_ratio: float = 0.15  # compressibility, [0, 0.5)
    yield_stress_pa: float = 800.0  # von Mises yield stress
    density_kg_m3: float = 1000.0
    gravity_m_s2: float = 9.81  # downwards
    table_friction: float = 5.0  # Coulomb coefficient at the table (the release's sticky table)

    def __post_init__(self):
        check_range("youngs_modulus_pa", self.youngs_modulus_pa, 0.0, 1e10, low_inclusive=False)
        check_range("poisson_ratio", self.poisson_ratio, 0.0, 0.5, high_inclusive=False)
        check_range("yield_stress_pa", self.yield_stress_pa, 0.0, 1e9, low_inclusive=False)
        check_range("density_kg_m3", self.density_kg_m3, 0.0, 1e5, low_inclusive=False)
        check_range("gravity_m_s2", self.gravity_m_s2, 0.0, 100.0)
        check_range("table_friction", self.table_friction, 0.0, 1000.0)

    @property
    def mu(self) -> float:
        return self.youngs_modulus_pa / (2 * (1 + self.poisson_ratio))

    @property
    def lam(self) -> float:
        nu = self.poisson_ratio
        return self.youngs_modulus_pa * nu / ((1 + nu) * (1 - 2 * nu))

    @property
    def sound_speed_m_s(self) -> float:
        """Dilatational (P-wave) speed, the fastest signal in the material."""
        return math.sqrt((self.lam + 2 * self.mu) / self.density_kg_m3)


@dataclass(frozen=True)
class SimConfig:
    """Everything that sizes one simulation. Build with `sim_config(profile, **overrides)`."""

    profile: str
    grid_size: int  # cells per axis of the cubic MPM grid
    domain_size_m: float  # edge of the cubic domain, centred on (0, 0) in x, y; the table at z = 0
    n_particles: int  # dough particles per environment
    substeps_per_step: int  # MPM substeps per env step
    substep_dt_s: float  # one substep [s]
    material: MaterialConfig = field(default_factory=MaterialConfig)
    boundary_cells: int = 3  # grid band at every face where walls (and the table, at the bottom) act
    max_step_translation_m: float = 0.01  # per env step, for the tool origin
    max_step_rotation_rad: float = 0.1  # per env step (the release: 0.1 rad)
    tool_lever_m: float = 0.05  # distance from the tool origin used to bound rotational tool speed
    contact_margin_m: float = 0.0  # tools are inflated by this much (0 -> half a cell, set in __post_init__)
    contact_softness_per_m: float = 0.0  # 0 = hard contact; ~1300 spreads contact over ~2 mm (for gradients)
    sdf_resolution: int = 64  # SDF grid cells per axis for each tool
    max_particle_speed_m_s: float = 5.0  # faster means the state exploded
    svd: str = "warm_jacobi"  # the particles' 3x3 SVD: warm-started Jacobi, cold "jacobi" or Taichi's "sifakis"

    def __post_init__(self):
        try:
            self._check_fields()
        except ConfigError as error:
            raise SimConfigError(str(error)) from None
        if self.contact_margin_m == 0.0:
            object.__setattr__(self, "contact_margin_m", 0.5 * self.dx)
        self.validate()

    def _check_fields(self) -> None:
        """Each field's type and range on its own; `validate` checks how they combine."""
        check_choice("profile", self.profile, PROFILES)
        check_choice("svd", self.svd, SVD_METHODS)
        check_instance("material", self.material, MaterialConfig)
        for name, low, high in (("grid_size", 16, 4096), ("n_particles", 1, 10**8), ("substeps_per_step", 1, 10**5),
                                ("boundary_cells", 1, 64), ("sdf_resolution", 8, 1024)):  # fmt: skip
            check_range(name, getattr(self, name), low, high, integer=True)
        for name, low, high in (("domain_size_m", 0.0, 100.0), ("substep_dt_s", 0.0, 1.0),
                                ("max_step_translation_m", 0.0, 1.0), ("max_step_rotation_rad", 0.0, math.pi),
                                ("tool_lever_m", 0.0, 10.0), ("max_particle_speed_m_s", 0.0, 1e4)):  # fmt: skip
            check_range(name, getattr(self, name), low, high, low_inclusive=False)
        check_range("contact_margin_m", self.contact_margin_m, 0.0, 1.0)
        check_range("contact_softness_per_m", self.contact_softness_per_m, 0.0, 1e6)

    @property
    def dx(self) -> float:
        return self.domain_size_m / self.grid_size

    @property
    def step_duration_s(self) -> float:
        return self.substeps_per_step * self.substep_dt_s

    @property
    def cfl(self) -> float:
        """Sound-speed CFL number c dt / dx; explicit MPM is unstable well before 1."""
        return self.material.sound_speed_m_s * self.substep_dt_s / self.dx

    @property
    def max_tool_speed_m_s(self) -> float:
        reach = self.max_step_translation_m + self.max_step_rotation_rad * self.tool_lever_m
        return reach / self.step_duration_s

    @property
    def tool_mach(self) -> float:
        """Fastest tool-surface speed over the sound speed; the dough is quasi-static while this is small."""
        return self.max_tool_speed_m_s / self.material.sound_speed_m_s

    def validate(self) -> None:
        m = self.material
        if self.profile not in PROFILES:
            raise SimConfigError(f"unknown profile {self.profile!r}; expected one of {PROFILES}")
        if self.svd not in SVD_METHODS:
            raise SimConfigError(f"unknown svd {self.svd!r}; expected one of {SVD_METHODS}")
        positive = {
            "youngs_modulus_pa": m.youngs_modulus_pa,
            "yield_stress_pa": m.yield_stress_pa,
            "density_kg_m3": m.density_kg_m3,
            "domain_size_m": self.domain_size_m,
            "substep_dt_s": self.substep_dt_s,
            "max_step_translation_m": self.max_step_translation_m,
            "contact_margin_m": self.contact_margin_m,
        }
        for name, value in positive.items():
            if not (value > 0 and math.isfinite(value)):
                raise SimConfigError(f"{name} must be positive and finite, got {value}")
        if not 0 <= m.poisson_ratio < 0.5:
            raise SimConfigError(f"poisson_ratio must be in [0, 0.5), got {m.poisson_ratio}")
        if m.gravity_m_s2 < 0 or m.table_friction < 0 or self.contact_softness_per_m < 0:
            raise SimConfigError("gravity, table friction and contact softness must not be negative")
        if self.grid_size < 16 or self.n_particles < 1 or self.substeps_per_step < 1:
            raise SimConfigError("need grid_size >= 16, n_particles >= 1, substeps_per_step >= 1")
        if self.sdf_resolution < 8:
            raise SimConfigError(f"sdf_resolution must be >= 8, got {self.sdf_resolution}")
        if self.cfl > 0.7:
            raise SimConfigError(
                f"substep_dt_s {self.substep_dt_s:.3g} s gives a CFL number of {self.cfl:.2f} (> 0.7) for a sound "
                f"speed of {m.sound_speed_m_s:.2f} m/s on a {self.dx * 1e3:.2f} mm grid: lower dt or stiffness"
            )
        if self.tool_mach > 0.2:
            raise SimConfigError(
                f"tools may move at {self.max_tool_speed_m_s:.2f} m/s, {self.tool_mach:.2f} of the sound speed "
                "(> 0.2, not quasi-static): add substeps or lower the per-step motion limits"
            )

    def describe(self) -> dict:
        return {
            "profile": self.profile,
            "grid_size": self.grid_size,
            "dx_mm": round(self.dx * 1e3, 3),
            "n_particles": self.n_particles,
            "substeps_per_step": self.substeps_per_step,
            "substep_dt_s": self.substep_dt_s,
            "step_duration_s": round(self.step_duration_s, 6),
            "cfl": round(self.cfl, 3),
            "tool_mach": round(self.tool_mach, 3),
            "svd": self.svd,
        }


_PROFILES = {
    # 64^3 over 32 cm: 5 mm cells. n_particles is the task-free default; `tasks.task_config` sizes it per task so
    # that every dough has at least 2.4 particles per cell (8192 give a 10 cm cube 1.0).
    "cpu": dict(grid_size=64, domain_size_m=0.32, n_particles=8192, substeps_per_step=32, substep_dt_s=3.4e-4),
    # The release's scale: 128^3 over its 0.5 m world (3.9 mm cells), 30k particles, 39 substeps.
    "paper": dict(grid_size=128, domain_size_m=0.5, n_particles=30000, substeps_per_step=39, substep_dt_s=2.77e-4),
}


def sim_config(profile: str = "cpu", **overrides) -> SimConfig:
    """The named profile with any field overridden (`material=MaterialConfig(...)` included)."""
    if profile not in _PROFILES:
        raise SimConfigError(f"unknown profile {profile!r}; expected one of {PROFILES}")
    return SimConfig(profile=profile, **{**_PROFILES[profile], **overrides})


@dataclass(frozen=True)
class TrajOptConfig:
    """The TrajOpt oracle: Adam on the actions through the differentiable simulator."""

    iterations: int = 200  # optimisation steps
    learning_rate: float = 0.02  # Adam, on actions in units of the per-step limits (the release's value)
    loss_points: int = 500  # dough and goal points in the Chamfer term (the release: 500)
    contact_weight: float = 1e-3  # weight of the tool-to-dough distance term (brings the tool into contact)
    softness_per_m: float = 1300.0  # contact softness while optimising (gradients through contact)
    seed: int = 0  # the loss points' seed

    def __post_init__(self):
        check_range("iterations", self.iterations, 0, 100000, integer=True)
        check_range("learning_rate", self.learning_rate, 0.0, 10.0, low_inclusive=False)
        check_range("loss_points", self.loss_points, 1, 1000000, integer=True)
        check_range("contact_weight", self.contact_weight, 0.0, 1000.0)
        check_range("softness_per_m", self.softness_per_m, 0.0, 1e6)
        check_range("seed", self.seed, 0, 2**63 - 1, integer=True)
