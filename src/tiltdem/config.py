"""The validated configuration of one run of the experiment.

Every field has a unit, an allowed range and a default; the defaults are the paper's values where
the paper speaks and the project's documented choices where it is silent (docs/physics.md).
Every length is in sphere diameters d, except ``diameter`` itself [m].
The fields are flat (``RunConfig.build(theta=...)``), but each belongs to one section of
``SECTIONS`` and says whether it changes the results (``section_of``, ``changes_results``; both
stored in the field's ``json_schema_extra``): only the fields that change the results enter the
run's identity, ``RunConfig.config_hash()``. Load from TOML with ``RunConfig.from_toml(path)``.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .contact.parameters import ContactLaw
from .errors import ConfigError

# The sections of the config: TOML table, and what it holds (docs/parameters.md, `tiltdem run --help`)
SECTIONS = {
    "physics": "the system and its contact law",
    "protocol": "the stages, the extractions and the measurements",
    "numerics": "time integration and neighbour lists",
    "output": "execution and output (how the run is computed and what it stores)",
}


def _in(section: str, changes_results: bool = True) -> dict[str, Any]:
    """A field's ``json_schema_extra``: its section of SECTIONS, and whether it changes the results
    (False only where a run gives the same trajectory and table, bit for bit, whatever its value)."""
    if section not in SECTIONS:
        raise ValueError(f"section {section!r} is not one of {', '.join(SECTIONS)}")
    return {"section": section, "changes_results": changes_results}


class RunConfig(BaseModel):
    """One run of the extraction protocol. Units in each field's description."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)  # TOML can write inf and nan

    # --- physics: the system
    scale: int = Field(1, ge=1, le=50, description="system scale s; N0 = 90, 372, 846, 1512, 2370 for s = 1..5 [-]",
                       json_schema_extra=_in("physics"))
    theta: float = Field(20.0, gt=0.0, lt=90.0, description="tilt of the plane from the horizontal [deg]",
                         json_schema_extra=_in("physics"))
    mu: float = Field(0.7, ge=0.0, le=10.0, description="Coulomb friction, sphere-sphere and sphere-wall [-]",
                      json_schema_extra=_in("physics"))
    fence_height: float = Field(0.17, gt=0.0, le=1.0, description="fence height h [d]", json_schema_extra=_in("physics"))
    fence_thickness: float = Field(0.1, gt=0.0, le=10.0, description="fence plate thickness [d]",
                                   json_schema_extra=_in("physics"))
    fence_gap: float = Field(0.0, ge=0.0, le=1.0, description="extra clearance between lattice and fence [d]",
                             json_schema_extra=_in("physics"))
    lattice_gap: float = Field(0.0, ge=0.0, le=0.1, description="initial gap between lattice neighbours [d]",
                               json_schema_extra=_in("physics"))
    diameter: float = Field(0.04, gt=0.0, le=10.0, description="sphere diameter d, the unit of the other lengths [m]",
                            json_schema_extra=_in("physics"))
    mass: float = Field(2.93e-3, gt=0.0, le=1e3, description="sphere mass m [kg]", json_schema_extra=_in("physics"))
    gravity: float = Field(9.8, gt=0.0, le=1e3, description="gravitational acceleration g [m/s^2]",
                           json_schema_extra=_in("physics"))

    # --- physics: the contact law
    kn: float = Field(1.0e4, gt=0.0, le=1e9, description="normal stiffness per contact k_n [N/m]",
                      json_schema_extra=_in("physics"))
    kt_ratio: float = Field(0.5, gt=0.0, le=10.0, description="tangential stiffness k_t / k_n [-]",
                            json_schema_extra=_in("physics"))
    restitution: float = Field(0.7, ge=1e-6, le=1.0, description="normal restitution e_n [-]",
                               json_schema_extra=_in("physics"))
    tangential_restitution: float = Field(0.7, ge=1e-6, le=1.0, description="restitution e_t setting c_t [-]",
                                          json_schema_extra=_in("physics"))
    normal_damping: Literal["clamped_exact", "classic"] = Field(
        "clamped_exact", description="c_n rule: exact e_n for the clamped law, or the unclamped formula [-]",
        json_schema_extra=_in("physics"))
    wall_mass: Literal["rigid", "yade"] = Field(
        "rigid", description="effective mass of sphere-wall contacts: m (rigid walls) or m/2 (YADE) [-]",
        json_schema_extra=_in("physics"))
    tangential_damping: Literal["restitution", "none"] = Field(
        "restitution", description="c_t from e_t with mass (2/7) m_eff, or 0 (YADE's Young route) [-]",
        json_schema_extra=_in("physics"))
    cundall_damping: float = Field(0.0, ge=0.0, lt=1.0, description="YADE's global (Cundall) damping lambda [-]",
                                   json_schema_extra=_in("physics"))

    # --- numerics
    dt: float = Field(4.0e-5, gt=0.0, description="time step; at most 0.2 pi / omega_max [s]",
                      json_schema_extra=_in("numerics"))
    skin: float = Field(0.1, gt=0.0, le=2.0, description="Verlet skin of the neighbour lists (when they are rebuilt; kept in "
                        "the identity, see below) [d]", json_schema_extra=_in("numerics"))
    vmax: float = Field(50.0, gt=0.0, description="speed above which the run stops as unstable [m/s]",
                        json_schema_extra=_in("numerics"))

    # --- protocol
    settle_time: float = Field(1.0, ge=0.0, le=1e4, description="settling under gravity [s]",
                               json_schema_extra=_in("protocol"))
    tilt_time: float = Field(0.0, ge=0.0, le=1e4,
                             description="first part of the settle in which the plane tilts from 0 to theta at a "
                                         "constant rate, g turned every trace_interval (0: the lattice is released "
                                         "at theta, the paper's); at most settle_time [s]",
                             json_schema_extra=_in("protocol"))
    shake_time: float = Field(2.0, ge=0.0, le=1e4, description="duration of the horizontal shake [s]",
                              json_schema_extra=_in("protocol"))
    shake_velocity: float = Field(0.1, ge=0.0, le=10.0, description="shake velocity amplitude v0 [m/s]",
                                  json_schema_extra=_in("protocol"))
    shake_period: float = Field(1.0, gt=0.0, le=1e4, description="shake period T [s]", json_schema_extra=_in("protocol"))
    rest_time: float = Field(1.0, ge=0.0, le=1e4, description="rest after the shake [s]", json_schema_extra=_in("protocol"))
    interval: float = Field(3.0, gt=0.0, le=1e4, description="time between extractions (the cap when adaptive) [s]",
                            json_schema_extra=_in("protocol"))
    adaptive_interval: bool = Field(False, description="extract as soon as the pile is at rest (rest_* criteria) [-]",
                                    json_schema_extra=_in("protocol"))
    rest_min_time: float = Field(0.15, gt=0.0, le=1e4, description="adaptive: never extract sooner than this after one [s]",
                                 json_schema_extra=_in("protocol"))
    rest_window: float = Field(0.1, gt=0.0, le=1e4, description="adaptive: the rest criteria must hold this long [s]",
                               json_schema_extra=_in("protocol"))
    rest_speed: float = Field(1e-8, gt=0.0, le=10.0, description="adaptive: fastest free sphere slower than this [m/s]",
                              json_schema_extra=_in("protocol"))
    rest_kinetic_energy: float = Field(1e-20, gt=0.0, le=1.0,
                                       description="adaptive: mean kinetic energy per sphere below this [J]",
                                       json_schema_extra=_in("protocol"))
    rest_check_every: float = Field(0.02, gt=0.0, le=1.0, description="adaptive: how often the criteria are checked "
                                    "(rounded down to a whole multiple of trace_interval) [s]",
                                    json_schema_extra=_in("protocol"))
    sleeping: bool = Field(False, description="let spheres at rest sleep between extractions (not integrated until a "
                           "force wakes them; engine.sleep; the sweeps' default with the adaptive interval, off for "
                           "single runs: docs/physics.md) [-]",
                           json_schema_extra=_in("protocol"))
    sleep_speed: float = Field(2e-9, gt=0.0, le=10.0, description="sleeping: a sphere slower than this (spin times R "
                               "too) may fall asleep; with the adaptive interval, so slow that a sleeper's kinetic "
                               "energy is below rest_kinetic_energy [m/s]", json_schema_extra=_in("protocol"))
    sleep_time: float = Field(0.05, gt=0.0, le=1e4, description="sleeping: ... once it has been that slow this long [s]",
                              json_schema_extra=_in("protocol"))
    sleep_imbalance: float = Field(1e-5, gt=0.0, le=1.0, description="sleeping: ... with a net force below this "
                                   "fraction of its weight (torque: of weight times R) [-]",
                                   json_schema_extra=_in("protocol"))
    wake_imbalance: float = Field(1e-4, gt=0.0, le=1.0, description="sleeping: a sleeping sphere wakes when its net "
                                  "force exceeds this fraction of its weight (torque: of weight times R) [-]",
                                  json_schema_extra=_in("protocol"))
    extraction_speed: float = Field(0.5, gt=0.0, le=100.0,
                                    description="imposed speed of an extracted sphere, normal to the floor [m/s]",
                                    json_schema_extra=_in("protocol"))
    max_extractions: int | None = Field(
        None, ge=0, description="stop after this many extractions (none: until the avalanche or an empty box) [-]",
        json_schema_extra=_in("protocol"))
    avalanche_threshold: float = Field(0.8, gt=0.0, le=1.0, description="r(n) above which an interval is an avalanche [-]",
                                       json_schema_extra=_in("protocol"))
    stop_after_avalanche: bool = Field(True, description="stop at the end of the avalanche's interval [-]",
                                       json_schema_extra=_in("protocol"))
    contact_threshold: float = Field(0.0, ge=0.0, le=0.025, description="overlap above which a contact counts in z [d]",
                                     json_schema_extra=_in("protocol"))
    seed: int = Field(1, ge=0, le=2**63 - 1, description="seed of the extraction order [-]",
                      json_schema_extra=_in("protocol"))
    extraction_order: tuple[int, ...] | None = Field(
        None, description="sphere ids to extract, in this order, instead of the seeded random pick (ids as in run.h5: "
                          "the lattice's row-major order from the downhill row); None: random [-]",
        json_schema_extra=_in("protocol"))
    extraction_order_missing: Literal["error", "skip"] = Field(
        "error", description="extraction_order: an id that is not inside when its turn comes stops the run with an "
                             "error naming the extraction, or is skipped [-]", json_schema_extra=_in("protocol"))

    # --- execution and output
    threads: int = Field(1, ge=1, le=256, description="Numba threads for the time step (> 1: the threaded passes; "
                         "the same bits) [-]", json_schema_extra=_in("output", changes_results=False))
    energy_balance: bool = Field(False, description="keep the energy balance: its table and trace columns, results that a "
                                 "run without it lacks (the same trajectory, about 1.4x the step's time, hence off by "
                                 "default) [-]",
                                 json_schema_extra=_in("output"))
    checkpoint_every: int = Field(5, ge=0, le=10**6, description="write a checkpoint every k extractions (0: never) [-]",
                                  json_schema_extra=_in("output", changes_results=False))
    snapshot_every: int = Field(1, ge=1, description="store a snapshot every k-th extraction (1: every one, for movies; "
                                "what run.h5 keeps, not the results) [-]",
                                json_schema_extra=_in("output", changes_results=False))
    snapshots_before_avalanche: int = Field(3, ge=0, le=100, description="snapshots kept before the avalanche (what "
                                            "run.h5 keeps, not the results) [-]",
                                            json_schema_extra=_in("output", changes_results=False))
    trace_interval: float = Field(0.01, gt=0.0, description="sampling of the kinetic-energy trace; also the grid of the "
                                  "adaptive interval's rest checks, so it changes adaptive runs [s]",
                                  json_schema_extra=_in("output"))
    frame_interval: float = Field(0.1, gt=0.0, le=10.0,
                                  description="time between the frames kept around the collapse (Fig. 4, movies; what "
                                              "run.h5 keeps, not the results) [s]",
                                  json_schema_extra=_in("output", changes_results=False))
    collapse_intervals: int = Field(3, ge=0, le=20,
                                    description="intervals up to the avalanche whose frames are stored (what run.h5 "
                                                "keeps, not the results) [-]",
                                    json_schema_extra=_in("output", changes_results=False))

    @model_validator(mode="after")
    def _check_speeds(self) -> "RunConfig":
        for name in ("extraction_speed", "shake_velocity"):
            if getattr(self, name) >= self.vmax:
                raise ValueError(f"{name} = {getattr(self, name):g} m/s must be below vmax = {self.vmax:g} m/s")
        return self

    @model_validator(mode="after")
    def _check_extraction_order(self) -> "RunConfig":
        if self.extraction_order is None:
            return self
        n0 = self.n0
        if not self.extraction_order:
            raise ValueError("extraction_order is empty: give at least one sphere id, or leave it out for the random pick")
        bad = [i for i in self.extraction_order if not 0 <= i < n0]
        if bad:
            raise ValueError(f"extraction_order has id {bad[0]}, ids must be in [0, {n0 - 1}] "
                             f"for N0 = {n0} (scale = {self.scale})")
        seen: set[int] = set()
        for k, i in enumerate(self.extraction_order):
            if i in seen:
                raise ValueError(f"extraction_order repeats id {i} (entry {k + 1}): a sphere can be extracted only once")
            seen.add(i)
        return self

    @model_validator(mode="after")
    def _check_rest(self) -> "RunConfig":
        if self.adaptive_interval and self.rest_min_time + self.rest_window > self.interval:
            raise ValueError(f"rest_min_time + rest_window = {self.rest_min_time + self.rest_window:g} s must not exceed "
                             f"interval = {self.interval:g} s (the adaptive interval's cap)")
        return self

    @model_validator(mode="after")
    def _check_sleep(self) -> "RunConfig":
        if self.wake_imbalance < self.sleep_imbalance:
            raise ValueError(f"wake_imbalance = {self.wake_imbalance:g} must be >= sleep_imbalance = "
                             f"{self.sleep_imbalance:g} (a sphere must not wake at the imbalance it fell asleep at)")
        # a sleeper counts as at rest in the adaptive interval's test: it must be, by both criteria
        sleeper_energy = 0.7 * self.mass * self.sleep_speed ** 2  # 1/2 m v^2 + 1/2 (2/5 m R^2) (v/R)^2
        if self.sleeping and self.adaptive_interval and (self.sleep_speed > self.rest_speed
                                                         or sleeper_energy > self.rest_kinetic_energy):
            raise ValueError(f"sleep_speed = {self.sleep_speed:g} m/s is too fast for the adaptive interval's rest test: a "
                             f"sphere may fall asleep with up to {sleeper_energy:.2g} J of kinetic energy, which then "
                             f"counts as 0; it must be <= rest_speed = {self.rest_speed:g} m/s and give at most "
                             f"rest_kinetic_energy = {self.rest_kinetic_energy:g} J (0.7 m sleep_speed^2), i.e. "
                             f"sleep_speed <= {math.sqrt(self.rest_kinetic_energy / (0.7 * self.mass)):.2g} m/s")
        if self.sleeping and self.energy_balance:
            raise ValueError("sleeping = true cannot be used with energy_balance = true (a sphere put to sleep loses "
                             "its last kinetic energy, which the balance has no term for)")
        return self

    @model_validator(mode="after")
    def _check_tilt(self) -> "RunConfig":
        if self.tilt_time > self.settle_time:
            raise ValueError(f"tilt_time = {self.tilt_time:g} s must be <= settle_time = {self.settle_time:g} s "
                             "(the plane tilts during the settle)")
        return self

    @model_validator(mode="after")
    def _check_dt(self) -> "RunConfig":
        try:
            dt_max = self.contact_law().max_stable_dt()
        except (ZeroDivisionError, OverflowError, ValueError) as exc:
            raise ValueError(f"kn = {self.kn:g} N/m with mass = {self.mass:g} kg gives no usable contact law "
                             f"({exc})") from None
        if not (math.isfinite(dt_max) and dt_max > 0.0):
            raise ValueError(f"kn = {self.kn:g} N/m with mass = {self.mass:g} kg gives no stable time step")
        if self.dt > dt_max:
            raise ValueError(f"dt = {self.dt:g} s is too large for stability: must be <= {dt_max:.3g} s "
                             f"(0.2 pi / omega_max for kn = {self.kn:g} N/m, m = {self.mass:g} kg)")
        return self

    # --- derived quantities
    @property
    def radius(self) -> float:
        return 0.5 * self.diameter

    @property
    def stage_time(self) -> float:
        """The simulated seconds of the stages before the first extraction: settle, shake, rest [s]."""
        return self.settle_time + self.shake_time + self.rest_time

    @property
    def n0(self) -> int:
        from .geometry.lattice import n_spheres
        return n_spheres(self.scale)

    @property
    def width(self) -> float:
        """W = 8 s d [m], the lattice's width."""
        return 8 * self.scale * self.diameter

    def contact_law(self) -> ContactLaw:
        return ContactLaw.from_restitution(
            mass=self.mass, kn=self.kn, kt_ratio=self.kt_ratio, e_n=self.restitution,
            e_t=self.tangential_restitution, mu=self.mu, normal_damping=self.normal_damping,
            wall_mass=self.wall_mass, tangential_damping=self.tangential_damping)

    def gravity_vector(self, theta: float | None = None) -> tuple[float, float, float]:
        """g in the plane's frame: g (0, -sin theta, -cos theta) [m/s^2], at ``theta`` [deg] if given
        (the plane tilting, ``tilt_time``), else at the run's."""
        th = math.radians(self.theta if theta is None else theta)
        return (0.0, -self.gravity * math.sin(th), -self.gravity * math.cos(th))

    # fields that name a run in its default folder
    NAME_FIELDS: ClassVar[tuple[str, ...]] = ("scale", "theta", "mu", "seed", "adaptive_interval", "sleeping")

    def protocol_label(self) -> str:
        """How the extractions are run: "fixed" or "adaptive" (the interval), then "+sleeping"."""
        return ("adaptive" if self.adaptive_interval else "fixed") + ("+sleeping" if self.sleeping else "")

    def run_name(self) -> str:
        """The default run folder's name: ``s{scale}-theta{theta}-mu{mu}-seed{seed}`` (``-order``
        instead of the seed for a given ``extraction_order``), then ``-adaptive`` for the adaptive
        interval, ``-sleeping`` for sleeping spheres and ``-`` a short hash of every other field that
        changes the results and differs from its default, and of theta and mu when the name rounds
        them: two configs with different results never share a name. Fields that do not change the
        results (``threads``, ``checkpoint_every``, the output cadences) are left out."""
        theta, mu = f"{self.theta:g}", f"{self.mu:g}"
        order = "order" if self.extraction_order is not None else f"seed{self.seed}"
        name = f"s{self.scale}-theta{theta}-mu{mu}-{order}"
        if self.adaptive_interval:
            name += "-adaptive"
        if self.sleeping:
            name += "-sleeping"
        rest = {k: v for k, v in self.changed_results().items() if k not in self.NAME_FIELDS}
        if float(theta) != self.theta or float(mu) != self.mu:  # the name rounds them
            rest.update(theta=self.theta, mu=self.mu)
        if self.extraction_order is not None and self.seed != default_values()["seed"]:
            rest["seed"] = self.seed
        if rest:
            name += "-" + hashlib.sha256(json.dumps(rest, sort_keys=True).encode()).hexdigest()[:8]
        return name

    def changed_results(self) -> dict[str, Any]:
        """The fields that change the results and differ from their defaults, as JSON values."""
        defaults = default_values()
        return {k: v for k, v in self.model_dump(mode="json").items() if k in RESULT_FIELDS and v != defaults[k]}

    def config_hash(self) -> str:
        """The run's identity: sha256 of the sorted JSON of ``changed_results()``, first 16 hex digits.

        A config is the defaults plus those fields, so the hash names every result it gives; a field
        that does not change the results (``threads``, ...) does not enter it, nor does a parameter a
        later tiltdem adds with a default. A changed default changes the hash of the configs that
        kept the old value (their runs are rightly run again). Used by the resume check, summary.json,
        run.h5 and the sweep catalog's key."""
        text = json.dumps(self.changed_results(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def result_differences(self, other: "RunConfig") -> list[str]:
        """Names of the fields that change the results and differ between ``self`` and ``other``."""
        mine, theirs = self.model_dump(mode="json"), other.model_dump(mode="json")
        return [k for k in RESULT_FIELDS if mine[k] != theirs[k]]

    # --- construction with readable errors
    @classmethod
    def build(cls, **values: Any) -> "RunConfig":
        """Validate ``values``; raise ConfigError naming the first bad parameter and its range."""
        try:
            return cls(**{k: v for k, v in values.items() if v is not None or k == "max_extractions"})
        except ValidationError as exc:
            raise _config_error(exc) from None

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> "RunConfig":
        """Read a TOML file of fields (top level, a [run] table or section tables: ``run_table``);
        ``overrides`` win."""
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError("config", f"file not found: {path}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError("config", f"{path} is not valid TOML: {exc}") from None
        data = run_table(data, str(path))
        data.update({k: v for k, v in overrides.items() if v is not None})
        return cls.build(**data)


@lru_cache(maxsize=1)
def default_values() -> dict[str, Any]:
    """Every field's default, as JSON values (computed once)."""
    return RunConfig().model_dump(mode="json")


def section_of(name: str) -> str:
    """The section of SECTIONS that field ``name`` belongs to."""
    return RunConfig.model_fields[name].json_schema_extra["section"]


def changes_results(name: str) -> bool:
    """Whether field ``name`` can change a run's results (trajectory, table, summary)."""
    return RunConfig.model_fields[name].json_schema_extra["changes_results"]


def fields_in(section: str) -> tuple[str, ...]:
    """The fields of one section, in their order in RunConfig."""
    return tuple(name for name in RunConfig.model_fields if section_of(name) == section)


RESULT_FIELDS = tuple(name for name in RunConfig.model_fields if changes_results(name))

# The fields that enter the initial stages (settle, shake, rest) and what a run folder holds at their
# end, the n = 0 checkpoint (``protocol.initial_states``): the system, its contact law and the
# numerics (all of physics and numerics), the stages' own times and shake, ``contact_threshold`` (z of
# the n = 0 row and of the settled pile), ``avalanche_threshold`` (whether n = 0 is an instant
# avalanche: its snapshot's reason, its frames written), ``energy_balance`` (table and trace columns),
# and what sets the stages' trace and collapse frames: ``trace_interval``, ``frame_interval``,
# ``collapse_intervals``, and ``adaptive_interval`` with ``rest_check_every`` (the adaptive interval's
# chunk, on which frames are taken, also in the stages). Every other field acts only after n = 0
# (``AFTER_STAGE_FIELDS``; a test checks that every field is in one of the two): the seed and the
# extraction order (the RNG is first drawn from at extraction 1), the interval and the adaptive rest
# criteria (the stages are never adaptive), the extraction speed, when to stop (max_extractions,
# stop_after_avalanche: decided from the n = 0 row, not in it), threads (the same bits) and the
# cadences of checkpoints and snapshots (the n = 0 snapshot is always kept, none is held before it).
STAGE_FIELDS = (*(name for name in RunConfig.model_fields if section_of(name) in ("physics", "numerics")),
                "settle_time", "tilt_time", "shake_time", "shake_velocity", "shake_period", "rest_time",
                "contact_threshold",
                "avalanche_threshold", "energy_balance", "trace_interval", "frame_interval", "collapse_intervals",
                "adaptive_interval", "rest_check_every")
AFTER_STAGE_FIELDS = ("interval", "rest_min_time", "rest_window", "rest_speed", "rest_kinetic_energy",
                      "sleeping", "sleep_speed", "sleep_time", "sleep_imbalance", "wake_imbalance",
                      "extraction_speed", "max_extractions", "stop_after_avalanche", "seed", "extraction_order",
                      "extraction_order_missing", "threads", "checkpoint_every", "snapshot_every",
                      "snapshots_before_avalanche")


# Stage fields added after initial states were first stored: at their default they stay out of
# ``stage_values``, so the states stored before they existed (which ran with that default) keep their keys
LATER_STAGE_FIELDS = ("tilt_time",)


def stage_values(cfg: RunConfig) -> dict[str, Any]:
    """The values of ``STAGE_FIELDS`` in ``cfg`` (JSON values): what its initial state depends on."""
    values = cfg.model_dump(mode="json")
    return {name: values[name] for name in STAGE_FIELDS
            if not (name in LATER_STAGE_FIELDS and values[name] == RunConfig.model_fields[name].default)}

SWEEP_TABLES = ("sweep", "grid", "points", "base")


def run_table(data: dict[str, Any], source: str = "config") -> dict[str, Any]:
    """The run parameters of a parsed TOML file: its top-level keys merged with its ``[run]`` table
    and its section tables (``[physics]``, ``[protocol]``, ``[numerics]``, ``[output]``: SECTIONS).

    A key given twice (at top level and in a table, or in two tables), a key in a section table it
    does not belong to, a table of another name (a sweep file's ``[sweep]``, ``[grid]``, ...) or a
    ``run`` or section that is not a table is refused with a ConfigError: no key is ever ignored.
    Unknown keys are left for ``RunConfig.build`` to refuse."""
    groups = ("run", *SECTIONS)
    tables = [k for k, v in data.items() if isinstance(v, (dict, list)) and k not in groups and not _is_value_list(v)]
    if any(t in SWEEP_TABLES for t in tables):
        raise ConfigError("config", f"{source} is a sweep file ([{'], ['.join(t for t in tables if t in SWEEP_TABLES)}]): "
                                    f"run it with `tiltdem sweep {source}`")
    if tables:
        raise ConfigError("config", f"{source}: unknown table(s) [{'], ['.join(tables)}]; run parameters go at top "
                                    f"level, under [run] or under their section ([{'], ['.join(SECTIONS)}])")
    merged = {k: v for k, v in data.items() if k not in groups}
    where = dict.fromkeys(merged, "at top level")
    for group in groups:
        if group not in data:
            continue
        table = data[group]
        if not isinstance(table, dict):
            raise ConfigError("config", f"{source}: `{group}` must be a table ([{group}]), got {table!r}")
        for key, value in table.items():
            if group != "run" and key in RunConfig.model_fields and section_of(key) != group:
                raise ConfigError(key, f"belongs under [{section_of(key)}], not [{group}] in {source}")
            if key in merged:
                raise ConfigError(key, f"given both {where[key]} and under [{group}] in {source}; keep one")
            merged[key] = value
            where[key] = f"under [{group}]"
    return merged


def _is_value_list(value: Any) -> bool:
    """A list that is a parameter's value (e.g. ``extraction_order``), not an array of tables."""
    return isinstance(value, list) and not any(isinstance(v, dict) for v in value)


def describe_range(name: str) -> str:
    """'must be in (0, 90) deg'-style description of a field's allowed values."""
    field = RunConfig.model_fields[name]
    lo = hi = None
    lo_open = hi_open = False
    for m in field.metadata:
        for attr, is_lo, open_ in (("gt", True, True), ("ge", True, False), ("lt", False, True), ("le", False, False)):
            v = getattr(m, attr, None)
            if v is not None:
                if is_lo:
                    lo, lo_open = v, open_
                else:
                    hi, hi_open = v, open_
    desc = field.description or ""
    unit = desc[desc.rfind("[") + 1: desc.rfind("]")] if "[" in desc else ""
    if lo is None and hi is None:
        return desc
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    lo_s = "-inf" if lo is None else _number(lo)
    hi_s = "inf" if hi is None else _number(hi)
    if hi is None:
        rng = f"> {lo_s}" if lo_open else f">= {lo_s}"
    else:
        rng = f"in {left}{lo_s}, {hi_s}{right}"
    return f"must be {rng}" + (f" {unit}" if unit and unit != "-" else "")


def _number(v: float | int) -> str:
    """A range bound as a person writes it: integers in full (2^63 - 1, not 9.22337e+18)."""
    return str(v) if isinstance(v, int) else f"{v:g}"


def describe_field(name: str) -> str:
    """'tilt of the plane from the horizontal [deg]; default 20, in (0, 90) deg': the --help text of a field."""
    field = RunConfig.model_fields[name]
    default = field.default
    if isinstance(default, bool):
        shown = "on" if default else "off"
    elif default is None:
        shown = "none"
    else:
        shown = _number(default) if isinstance(default, (int, float)) else str(default)
    rng = describe_range(name)
    rng = "" if rng == field.description else "; " + rng.removeprefix("must be ")
    return f"{field.description}; default {shown}{rng}"


def _config_error(exc: ValidationError) -> ConfigError:
    err = exc.errors()[0]
    loc = err.get("loc") or ()
    name = str(loc[0]) if loc else "config"
    value = err.get("input")
    if name in RunConfig.model_fields and err.get("type") in {"greater_than", "greater_than_equal", "less_than",
                                                               "less_than_equal"}:
        return ConfigError(name, f"got {value!r}, {describe_range(name)}")
    if err.get("type") == "extra_forbidden":
        return ConfigError(name, "unknown parameter")
    msg = err.get("msg", "invalid value")
    if name == "config" or not loc:
        # model-level checks: the message starts with the parameter's name
        text = msg.removeprefix("Value error, ")
        first = text.split(" ", 1)[0]
        return ConfigError(first if first in RunConfig.model_fields else "config", text)
    return ConfigError(name, f"got {value!r}: {msg}")


def parameters_markdown() -> str:
    """The tables of docs/parameters.md, one per section, generated from the fields (a test keeps the
    file in sync)."""
    lines = []
    for section, what in SECTIONS.items():
        lines += [f"### `[{section}]`: {what}", "", "| name | default | allowed | changes results | meaning [unit] |",
                  "|---|---|---|---|---|"]
        for name in fields_in(section):
            field = RunConfig.model_fields[name]
            allowed = describe_range(name) if any(
                getattr(m, a, None) is not None for m in field.metadata for a in ("gt", "ge", "lt", "le")) else ""
            if not allowed and hasattr(field.annotation, "__args__") and all(
                    isinstance(a, str) for a in field.annotation.__args__):
                allowed = " / ".join(f"`{a}`" for a in field.annotation.__args__)
            allowed = allowed.removeprefix("must be ")
            results = "yes" if changes_results(name) else "no"
            lines.append(f"| `{name}` | {field.default!r} | {allowed} | {results} | {field.description} |")
        lines.append("")
    return "\n".join(lines)
