"""Scenario configuration: frozen, typed dataclasses with the paper's scenario as defaults.

Every parameter of MODEL.md §2.1 (given by the paper) and §2.2 (settled defaults) lives here, once.
Sections nest into one `Scenario`; sweeps use `dataclasses.replace`, files use TOML
(`load_scenario` / `save_scenario`). Every instance is validated on construction, so a bad value
from a file, the CLI or `replace` fails with a `ConfigError` naming the field.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin


class ConfigError(ValueError):
    """A scenario value is missing, mistyped, out of range or unknown. `field` is its dotted path."""

    def __init__(self, field_path: str, message: str) -> None:
        super().__init__(f"{field_path}: {message}")
        self.field = field_path
        self.reason = message


def _f(default: Any, doc: str, *, lo: float | None = None, hi: float | None = None,
       lo_open: bool = False) -> Any:
    """A field with a docstring and an optional range [lo, hi] (lo exclusive when `lo_open`)."""
    return field(default=default, metadata={"doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open})


class _Section:
    """Mixin: type and range checks on construction; cross-field checks in `_check`."""

    def __post_init__(self) -> None:
        _validate(self, type(self).__name__)
        self._check()

    def _check(self) -> None:  # pragma: no cover - overridden where needed
        return None


@dataclass(frozen=True)
class Area(_Section):
    """The served rectangle, ground coordinates x in [0, width], y in [0, height] (MODEL.md §1.1)."""

    width_m: float = _f(600.0, "extent along x (north in MAVLink local NED)", lo=0, lo_open=True)
    height_m: float = _f(400.0, "extent along y (east in MAVLink local NED)", lo=0, lo_open=True)
    origin_lat_deg: float = _f(22.3364, "latitude of the area corner (0, 0), for GLOBAL_POSITION_INT",
                               lo=-90, hi=90)
    origin_lon_deg: float = _f(114.2655, "longitude of the area corner (0, 0)", lo=-180, hi=180)
    origin_alt_m: float = _f(0.0, "ground altitude (AMSL) of the area", lo=-500, hi=9000)


@dataclass(frozen=True)
class Sensors(_Section):
    """The L ground sensors and their data (MODEL.md §1.4-1.6)."""

    count: int = _f(20000, "number of sensors L", lo=1)
    rate_min_bits: float = _f(250.0, "lower end of the mean rate lam ~ U[min, max], bits per rate_unit", lo=0)
    rate_max_bits: float = _f(300.0, "upper end of the mean rate, bits per rate_unit", lo=0)
    rate_unit: Literal["slot", "second"] = _f(
        "slot", "unit of rate_min_bits / rate_max_bits: slot (the paper), second (times tau per slot; authors' sim)")
    rate_scope: Literal["sensor", "region"] = _f(
        "sensor", "sensor: each sensor's mean drawn once; region: one mean per terrain region, shared by its "
                  "sensors (authors' sim)")
    rate_redraw_min: float = _f(1.0, "each slot a region's rate is U[redraw_min, redraw_max] x its mean "
                                     "(1, 1: no redraw; authors' sim: 0.9, 1.2)", lo=0)
    rate_redraw_max: float = _f(1.0, "upper end of the per-slot redraw factor", lo=0)
    border_m: float = _f(0.0, "sensors are placed at least this far from the area's border (authors' sim: 10)", lo=0)
    arrival_cap_bits: int = _f(1000, "A_max: arrivals per slot are min(Poisson(lam_l), A_max)", lo=0)
    uplink_bps: float = _f(2000.0, "sensor-to-UAV rate; upload cap per slot B_l = uplink_bps * tau", lo=0)

    def _check(self) -> None:
        if self.rate_min_bits > self.rate_max_bits:
            raise ConfigError("Sensors.rate_min_bits", "must not exceed rate_max_bits")
        if self.rate_redraw_min > self.rate_redraw_max:
            raise ConfigError("Sensors.rate_redraw_min", "must not exceed rate_redraw_max")
        if (self.rate_redraw_min, self.rate_redraw_max) != (1.0, 1.0) and self.rate_scope != "region":
            raise ConfigError("Sensors.rate_redraw_min", "a per-slot redraw needs rate_scope = \"region\"")

    def rate_per_slot(self, slot_s: float) -> float:
        """Bits per slot of one unit of rate_min_bits / rate_max_bits."""
        return slot_s if self.rate_unit == "second" else 1.0


@dataclass(frozen=True)
class Fleet(_Section):
    """The K UAV base stations and their motion (MODEL.md §1.3, §1.5)."""

    count: int = _f(9, "number of UAVs K", lo=1, hi=250)
    coverage_radius_m: float = _f(60.0, "r_c: a sensor within this ground distance can upload", lo=0, lo_open=True)
    step_m: float = _f(8.0, "v: distance flown per path step (3.2 m/s at the defaults)", lo=0)
    slots_per_step: int = _f(5, "system slots per path step (tau_p = slots_per_step * tau)", lo=1)
    motion: Literal["jump", "glide"] = _f(
        "jump", "jump: the sensors see the path step's waypoint for all its slots (the paper); glide: the UAV "
                "flies step_m / slots_per_step per slot towards it, coverage and d_k every slot (authors' sim)")


@dataclass(frozen=True)
class Terrain(_Section):
    """Regions of Al-Hourani environments, each UAV at the optimal altitude of its region (MODEL.md §1.2)."""

    regions_x: int = _f(5, "regions along x", lo=1)
    regions_y: int = _f(4, "regions along y", lo=1)
    environments: tuple[str, ...] = _f(("suburban", "urban", "dense_urban"),
                                       "environments regions are drawn from (names of ENVIRONMENTS)")
    carrier_hz: float = _f(2e9, "f_c; cancels out of the optimal angle, logged only", lo=0, lo_open=True)

    def _check(self) -> None:
        if not self.environments:
            raise ConfigError("Terrain.environments", "needs at least one environment")
        for name in self.environments:
            if name not in ENVIRONMENTS:
                raise ConfigError("Terrain.environments", f"unknown environment {name!r}; "
                                  f"known: {sorted(ENVIRONMENTS)}")


@dataclass(frozen=True)
class Compute(_Section):
    """The UAV's on-board edge processor (MODEL.md §1.10)."""

    f_max_hz: float = _f(2e9, "maximum CPU frequency", lo=0)
    kappa: float = _f(1e-26, "effective switched capacitance: p = kappa f^3", lo=0)
    cycles_per_bit: float = _f(3000.0, "c_cpu (paper L_k)", lo=0, lo_open=True)


@dataclass(frozen=True)
class Radio(_Section):
    """The UAV-to-cloud link (MODEL.md §1.10, §2.2)."""

    bandwidth_hz: float = _f(2e6, "W, shared by all UAVs", lo=0, lo_open=True)
    p_max_w: float = _f(5.0, "maximum transmit power", lo=0)
    noise_dbm_per_hz: float = _f(-167.0, "N0 in dBm/Hz", lo=-250, hi=0)
    g0: float = _f(1e-4, "path-loss constant at d0", lo=0, lo_open=True)
    d0_m: float = _f(1.0, "reference distance", lo=0, lo_open=True)
    path_loss_exp: float = _f(4.0, "n_pl (paper theta)", lo=0)
    bw_floor: float = _f(1e-3, "eps_bw: every UAV keeps at least this bandwidth share", lo=0, lo_open=True)
    distance_mode: Literal["gateway", "fixed"] = _f(
        "gateway", "gateway: d_k = max(min_distance_m, ground distance to the gateway); fixed: d_k = fixed_distance_m")
    gateway_x_m: float = _f(300.0, "cloud gateway ground position, x")
    gateway_y_m: float = _f(200.0, "cloud gateway ground position, y")
    min_distance_m: float = _f(50.0, "floor on the gateway distance", lo=0, lo_open=True)
    fixed_distance_m: float = _f(300.0, "d_k for every UAV in fixed mode", lo=0, lo_open=True)

    @property
    def noise_w_per_hz(self) -> float:
        """N0 in W/Hz: 10^((dBm - 30)/10)."""
        return 10.0 ** ((self.noise_dbm_per_hz - 30.0) / 10.0)


@dataclass(frozen=True)
class Lyapunov(_Section):
    """Drift-plus-penalty control and its solver's stopping rules (MODEL.md §1.11, §2.2)."""

    V: float = _f(6e9, "penalty weight, bits^2/W", lo=0)
    alternation_rounds: int = _f(50, "P3-B alternation: at most this many rounds", lo=1)
    alternation_tol: float = _f(1e-6, "stop when max |delta a| is below this and the objective is flat", lo=0)
    mu_iterations: int = _f(100, "bisection steps on the multiplier mu", lo=1)
    mu_tol: float = _f(1e-9, "stop the multiplier search when |sum a - 1| <= this", lo=0)


@dataclass(frozen=True)
class Learning(_Section):
    """Observation (Alg. 3), DQN (Alg. 1) and exploration (MODEL.md §1.7-1.9, §2.2)."""

    sight_m: int = _f(3, "cell side delta in metres: 2 (M = 168) or 3 (M = 252)", lo=1, hi=10)
    grid: int = _f(84, "R, cells per side of the observation", lo=8, hi=512)
    overlap_penalty: float = _f(8000.0, "Phi_u, subtracted per other UAV covering a cell; also the input scale",
                                lo=0, lo_open=True)
    discount: float = _f(0.8, "g_disc (paper gamma)", lo=0, hi=1)
    eps_start: float = _f(0.97, "exploration rate after each reset", lo=0, hi=1)
    eps_decay: float = _f(0.92, "multiplier per path step", lo=0, hi=1)
    eps_reset_slots: int = _f(300, "reset exploration to eps_start every this many system slots", lo=1)
    alpha_max: float = _f(0.9, "cap on the adaptive rate alpha", lo=0, lo_open=True, hi=1)
    alpha_balance: bool = _f(True, "alpha = 1/(rho_j sqrt(t_p)); False: the paper's ablation 1/sqrt(t_p)")
    replay_size: int = _f(100_000, "replay memory capacity E (samples)", lo=1)
    batch_size: int = _f(32, "minibatch size", lo=1)
    target_sync: int = _f(100, "G: gradient steps between target-network copies", lo=1)
    learning_rate: float = _f(2.5e-4, "Adam step size", lo=0, lo_open=True)
    warmup: int = _f(32, "start gradient steps once the replay holds this many samples", lo=1)
    train_every: int = _f(1, "gradient steps are taken every this many path steps", lo=1)
    reward_scale_bits: float = _f(1e6, "reward = bits collected in the path step / this", lo=0, lo_open=True)

    @property
    def side_m(self) -> float:
        """M, the side of the observation square."""
        return float(self.sight_m * self.grid)


@dataclass(frozen=True)
class Scenario(_Section):
    """One run's world: every section, the slot length and the seed."""

    slot_s: float = _f(0.5, "tau, the system slot", lo=0, lo_open=True)
    seed: int = _f(0, "root seed: one SeedSequence spawns every component's stream", lo=0)
    area: Area = field(default_factory=Area, metadata={"doc": "served rectangle"})
    sensors: Sensors = field(default_factory=Sensors, metadata={"doc": "ground sensors"})
    fleet: Fleet = field(default_factory=Fleet, metadata={"doc": "UAV base stations"})
    terrain: Terrain = field(default_factory=Terrain, metadata={"doc": "terrain regions"})
    compute: Compute = field(default_factory=Compute, metadata={"doc": "edge processor"})
    radio: Radio = field(default_factory=Radio, metadata={"doc": "UAV-cloud link"})
    lyapunov: Lyapunov = field(default_factory=Lyapunov, metadata={"doc": "resource control"})
    learning: Learning = field(default_factory=Learning, metadata={"doc": "path planner"})

    def _check(self) -> None:
        if self.fleet.count * self.radio.bw_floor > 1.0:
            raise ConfigError("radio.bw_floor", f"K x bw_floor = {self.fleet.count} x {self.radio.bw_floor} > 1")
        if self.sensors.rate_scope == "region" and self.sensors.arrival_cap_bits < self.peak_rate_bits * 4 + 100:
            # the lazy draw of a region's pending arrivals is one Poisson of their summed rates, exact only
            # while the cap never binds; this margin (mean + 4 sd + ...) keeps P(cap binds) far below 1e-30
            raise ConfigError("sensors.arrival_cap_bits", f"regional rates need a cap that never binds: "
                              f"at least {self.peak_rate_bits * 4 + 100:g} bits for a peak rate of "
                              f"{self.peak_rate_bits:g} bits/slot")

    @property
    def peak_rate_bits(self) -> float:
        """The largest mean arrival of a sensor in one slot, bits."""
        s = self.sensors
        return s.rate_max_bits * s.rate_redraw_max * s.rate_per_slot(self.slot_s)

    @property
    def upload_cap_bits(self) -> float:
        """B_l, bits a covered sensor may upload per slot."""
        return self.sensors.uplink_bps * self.slot_s

    def with_(self, **sections: Any) -> Scenario:
        """Replace fields of nested sections: `s.with_(fleet={"count": 6}, learning={"sight_m": 2})`."""
        changes: dict[str, Any] = {}
        for name, value in sections.items():
            current = getattr(self, name)
            changes[name] = dataclasses.replace(current, **value) if isinstance(value, dict) else value
        return dataclasses.replace(self, **changes)


# Al-Hourani 2014 environments: (a_env, b_env, eta_LOS dB, eta_NLOS dB) (MODEL.md §2.2).
ENVIRONMENTS: dict[str, tuple[float, float, float, float]] = {
    "suburban": (4.88, 0.43, 0.1, 21.0),
    "urban": (9.61, 0.16, 1.0, 20.0),
    "dense_urban": (12.08, 0.11, 1.6, 23.0),
}


# ---------------------------------------------------------------------------------------------
# Validation


def _type_ok(value: Any, tp: Any) -> bool:
    origin = get_origin(tp)
    if tp is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp in (bool, str):
        return isinstance(value, tp)
    if origin is Literal:
        return value in get_args(tp)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_type_ok(v, args[0]) for v in value)
        return len(value) == len(args) and all(_type_ok(v, a) for v, a in zip(value, args, strict=True))
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, a) for a in get_args(tp))
    return isinstance(value, tp)


def _validate(obj: Any, prefix: str) -> None:
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        path = f"{prefix}.{f.name}"
        if not _type_ok(value, hints[f.name]):
            raise ConfigError(path, f"expected {_type_name(hints[f.name])}, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(path, f"must be finite, got {value!r}")
        lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
        if lo is not None and (value < lo or (f.metadata.get("lo_open") and value == lo)):
            op = ">" if f.metadata.get("lo_open") else ">="
            raise ConfigError(path, f"must be {op} {lo}, got {value!r}")
        if hi is not None and value > hi:
            raise ConfigError(path, f"must be <= {hi}, got {value!r}")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


# ---------------------------------------------------------------------------------------------
# TOML


def scenario_from_dict(data: dict[str, Any]) -> Scenario:
    """Build a Scenario from nested plain data (a parsed TOML file); missing keys keep defaults."""
    return _build(Scenario, data, "")


def _build(cls: Any, data: Any, prefix: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(prefix or cls.__name__, f"expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for key in data:
        if key not in names:
            raise ConfigError(f"{prefix}{key}", f"unknown key (known: {', '.join(sorted(names))})")
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            kwargs[key] = _build(tp, value, f"{prefix}{key}.")
        elif get_origin(tp) is tuple and isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except ConfigError as err:
        # Re-anchor "ClassName.field" onto the file's dotted path ("fleet.count").
        head = cls.__name__ + "."
        path = prefix + err.field[len(head):] if err.field.startswith(head) else err.field
        raise ConfigError(path, err.reason) from None


def scenario_to_dict(scn: Scenario) -> dict[str, Any]:
    """Nested plain data, tuples as lists (what TOML and JSON hold)."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    out = conv(scn)
    assert isinstance(out, dict)
    return out


def load_scenario(path: str | Path) -> Scenario:
    """Read a TOML scenario file; raises ConfigError (bad content) or FileNotFoundError."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(p), f"not valid TOML: {err}") from None
    return scenario_from_dict(data)


def save_scenario(scn: Scenario, path: str | Path) -> None:
    """Write a TOML file that `load_scenario` reads back to an equal Scenario."""
    Path(path).write_text(dumps_toml(scenario_to_dict(scn)))


def dumps_toml(data: dict[str, Any]) -> str:
    """Minimal TOML writer for nested tables of scalars and lists (what a Scenario holds)."""
    lines: list[str] = []
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    lines += [f"{k} = {_toml_value(v)}" for k, v in scalars.items()]
    for name, table in tables.items():
        lines += ["", f"[{name}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")
