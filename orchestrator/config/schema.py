"""The experiment config schema: every section as a pydantic model, the paper's symbol beside each field.

Every key is documented in configs/README.md. Unknown keys are errors: a typo must never
be silently ignored.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator

from haptic_coop.network.auth import SECURITY_MODES
from haptic_coop.network.wire.topology import TOPOLOGIES
from haptic_coop.orchestrator.config.errors import ConfigError
from haptic_coop.orchestrator.config.fields import Finite, NonNegative, Positive, _NoBool, _Strict
from haptic_coop.orchestrator.config.hosts import HostConfig, check_hosts, check_security
from haptic_coop.orchestrator.config.network import NetworkConfig
from haptic_coop.orchestrator.config.scenario import ForceProfile, HandConfig, check_users
from haptic_coop.peer.device.driver import REALTIME_ONLY, DeviceError, factory
from haptic_coop.peer.device.safety import DRIVER_OPTION_KEYS, SAFETY_KEYS
from haptic_coop.peer.model import schemes
from haptic_coop.peer.model.dynamics import INTEGRATORS
from haptic_coop.peer.model.params import CLOCKS, DEVICE_MODEL, ROLES, SERVER, USER
from haptic_coop.peer.model.schemes.wave import WAVE_LINES


class SvoConfig(_Strict):
    mass_kg: Positive = 0.15  # m_O, total mass of the shared virtual object, split equally over N copies
    damping: NonNegative = 5.0  # b_O [N·s/m], inherited by every copy
    x0_m: Finite = 0.0  # initial position of every copy


class CoordinationConfig(_Strict):
    stiffness: NonNegative = 2000.0  # K_T [N/m]
    damping: NonNegative = 30.0  # B_T [N·s/m]
    # scheme wave only (peer.model.schemes.wave, docs/schemes.md)
    wave_impedance: Positive = 30.0  # b [N·s/m]: the junction's total wave impedance (split) or each line's
    wave_lines: Literal[WAVE_LINES] = "split"  # type: ignore[valid-type]  # split: b_l = b/(N−1); each: b_l = b
    wave_absorption: Annotated[float, _NoBool, Field(ge=0, lt=1, allow_inf_nan=False)] = 0.5  # ε (1: lossless again)
    wave_attenuation: Annotated[float, _NoBool, Field(ge=0, lt=1, allow_inf_nan=False)] = 0.0  # α, lost per line pass
    wave_drift_gain: NonNegative = 0.0  # λ [1/s]: remote junctions' position error as a velocity command (0: off)


class DeviceConfig(_Strict):
    mass_kg: Positive = 0.5  # m_HD
    damping: NonNegative = 5.0  # b_HD [N·s/m]


class CouplingConfig(_Strict):
    stiffness: NonNegative = 2000.0  # K_VC [N/m]
    damping: NonNegative = 3.0  # B_VC [N·s/m]


class DeviceOverride(_Strict):
    """A user's device: the model's (``driver: model``, m_HD and b_HD) or a driver's (peer.device:
    its position and velocity read each update, the coupler force commanded through the safety
    layer's limit, ramp and watchdog). docs/devices.md."""

    mass_kg: Positive | None = None  # m_HD (driver model)
    damping: NonNegative | None = None  # b_HD [N·s/m] (driver model)
    driver: str = DEVICE_MODEL  # model, replay, fake, touch, forcedimension, an installed one, or module:ATTRIBUTE
    force_limit_n: NonNegative | None = None  # |F| commanded at most [N] (default peer.device.safety's)
    ramp_s: NonNegative | None = None  # force output ramps up over this long once armed [s]
    watchdog_s: Positive | None = None  # no command for this long: force zero, latched [s]
    source: str | None = None  # replay: a run folder, its trace.npz, or a CSV of t, x[, v]
    source_user: Annotated[int, _NoBool, Field(ge=0)] | None = None  # replay: which user of that run
    axis: Annotated[int, _NoBool, Field(ge=0, le=2)] | None = None  # touch, forcedimension: x, y or z
    options: dict[str, Any] = {}  # anything else the driver takes (a lab's own)

    @model_validator(mode="after")
    def _driver(self):
        model_keys = [k for k in ("mass_kg", "damping") if getattr(self, k) is not None]
        driver_keys = [k for k in DRIVER_KEYS if getattr(self, k) not in (None, {})]
        if self.driver == DEVICE_MODEL:
            if driver_keys:
                raise ValueError(f"{driver_keys[0]}: only for a device driver, and driver is {DEVICE_MODEL!r}")
            return self
        if model_keys:
            raise ValueError(f"{model_keys[0]}: the model's device parameter, but driver is {self.driver!r}")
        try:
            factory(self.driver)
        except DeviceError as exc:
            raise ValueError(str(exc).removeprefix("device.")) from None
        if self.driver == "replay" and not self.source:
            raise ValueError("source: driver 'replay' needs one (a run folder, its trace.npz, or a CSV)")
        return self


DRIVER_KEYS = (*SAFETY_KEYS, *DRIVER_OPTION_KEYS, "options")  # a driver's keys: none with the model's device


class CouplingOverride(_Strict):
    stiffness: NonNegative | None = None
    damping: NonNegative | None = None


class UserConfig(_Strict):
    """One user: what drives the device (exactly one of ``force_n``, ``force``, ``hand``), when it takes part.

    ``role: server`` marks a scheme's server node (``centralized``): derived from the scheme, never
    written by hand (:meth:`Config._server_nodes`), placed last, with no drive of its own.
    """

    force_n: Finite | None = None  # F_h [N], a constant push
    force: ForceProfile | None = None  # F_h(t) [N], a force profile (peer.model.profiles)
    hand: HandConfig | None = None  # the user as a spring-damper toward a target x_t(t)
    x0_m: Finite = 0.0  # initial device position x_HD(0) [m] (a joiner's device starts there too)
    join_s: NonNegative = 0.0  # t_join [s]: when the user joins (0: from the start)
    leave_s: Positive | None = None  # t_leave [s]: when the user leaves (none: stays)
    device: DeviceOverride | None = None
    coupling: CouplingOverride | None = None
    role: Literal[ROLES] = USER  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _one_drive(self):
        given = [k for k in ("force_n", "force", "hand") if getattr(self, k) is not None]
        if self.role == SERVER:  # none needed (Config._server_nodes refuses one that pushes)
            return self
        if self.device is not None and self.device.driver != DEVICE_MODEL:  # a person is at that device
            given = [k for k in given if not (k == "force_n" and self.force_n == 0.0)]  # as resolved: none
            if given:
                raise ValueError(f"{given[0]}: the user's device is driver {self.device.driver!r}: its hand is real")
            self.force_n = 0.0  # F_h is not modelled (the trace's f_human: 0)
            return self
        if len(given) != 1:
            got = " and ".join(given) if given else "none"
            raise ValueError(f"needs exactly one of force_n (constant), force (a profile) or hand, got {got}")
        return self


# The analysis commands' bound (stability, scale, sweep); a run launches at most
# orchestrator.engine.run.MAX_PEERS processes.
MAX_USERS = 10_000


class UserPattern(_Strict):
    """``users: {count: N, force_n: F, x0_m: X}``: the paper's pattern generalised to N.

    Users at even indices push +F and start at -X; users at odd indices share the opposite
    push equally, so the forces sum to zero (N = 3 gives the paper's 5, -10, 5 N and
    -0.15, 0.15, -0.15 m). N = 2 gives +F, -F.
    """

    count: Annotated[int, _NoBool, Field(ge=2, le=MAX_USERS)]
    force_n: Finite = 5.0
    x0_m: Finite = 0.15

    def expand(self) -> list[UserConfig]:
        n_push = (self.count + 1) // 2
        n_pull = self.count // 2
        pull = -self.force_n * n_push / n_pull
        return [
            UserConfig(force_n=self.force_n if i % 2 == 0 else pull, x0_m=-self.x0_m if i % 2 == 0 else self.x0_m)
            for i in range(self.count)
        ]


class ZenohConfig(_Strict):
    """Passed to every peer's Zenoh session. By default each peer listens on 127.0.0.1 only,
    on a free port chosen at launch, with multicast scouting off."""

    # the topology (network.wire.topology): peer = peers mesh; client = peers are clients of
    # a router the orchestrator opens
    mode: Literal[TOPOLOGIES] = "peer"  # type: ignore[valid-type]
    listen: list[str] | None = None  # the orchestrator's endpoints, e.g. ["tcp/0.0.0.0:7447"]; None: derived
    connect: list[str] = []  # extra endpoints to connect to (routers, peers on other hosts)
    multicast_scouting: bool = False
    options: dict[str, Any] = {}  # raw Zenoh config keys (dotted path → JSON value), passed through


class SecurityConfig(_Strict):
    """How the run's processes trust each other (network.auth.SECURITY_MODES): ``tls`` every
    process its own certificate from a per-run authority and Zenoh's access control on it;
    ``usrpwd`` one user/password pair for the run; ``none`` an open run. Unset: ``tls`` when
    any host or endpoint of the run is beyond the loopback, else network.auth.LOOPBACK_SECURITY."""

    mode: Literal[SECURITY_MODES] | None = None  # type: ignore[valid-type]


class Config(_Strict):
    name: str = "experiment"
    # the coordination scheme: a built-in or installed one by name, or package.module:ATTRIBUTE (peer.model.schemes)
    scheme: str = "averaged"
    clock: Literal[CLOCKS] = "realtime"  # type: ignore[valid-type]
    integrator: Literal[INTEGRATORS] = "forward_euler"  # type: ignore[valid-type]
    duration_s: Annotated[float, Field(gt=0, le=3600, allow_inf_nan=False)] = 2.0
    rate_hz: Annotated[float, Field(gt=0, le=100_000, allow_inf_nan=False)] = 1000.0  # 1/T
    svo: SvoConfig = SvoConfig()
    coordination: CoordinationConfig = CoordinationConfig()
    device: DeviceConfig = DeviceConfig()
    coupling: CouplingConfig = CouplingConfig()
    network: NetworkConfig = NetworkConfig()
    zenoh: ZenohConfig = ZenohConfig()
    security: SecurityConfig = SecurityConfig()
    hosts: list[HostConfig] | None = None  # one per user, in user order; None: every peer local
    users: list[UserConfig] | UserPattern

    @field_validator("scheme")
    @classmethod
    def _scheme(cls, v: str) -> str:
        try:
            schemes.get(v)
        except schemes.SchemeError as exc:
            raise ValueError(exc.problem) from None
        return v

    @field_validator("users", mode="after")
    @classmethod
    def _expand_users(cls, users):
        if isinstance(users, UserPattern):
            return users.expand()
        if len(users) < 2:
            raise ValueError(f"need at least 2 users, got {len(users)}")
        return users

    @model_validator(mode="after")
    def _server_nodes(self):
        # A scheme's server nodes are derived, never given: the users stay the humans, and a
        # resolved config (or a variant of it with another scheme) validates to the same nodes.
        humans = [u for u in self.users if u.role != SERVER]
        after = False
        for i, u in enumerate(self.users):
            if u.role != SERVER:
                if after:
                    raise ConfigError(f"users[{i}]: a user after the server node (a server comes last)")
                continue
            after = True
            given = [k for k in ("force", "hand", "leave_s", "device", "coupling") if getattr(u, k) is not None]
            given += [k for k in ("force_n", "join_s") if getattr(u, k)]
            if given:
                raise ConfigError(f"users[{i}].{given[0]}: the server node has no drive and takes part throughout")
        servers = int(getattr(schemes.get(self.scheme), "servers", 0))
        x0 = self.svo.x0_m
        self.users = humans + [UserConfig(force_n=0.0, x0_m=x0, role=SERVER) for _ in range(servers)]
        return self

    @model_validator(mode="after")
    def _devices_need_a_clock(self):
        for i, u in enumerate(self.users):
            if u.device is not None and u.device.driver in REALTIME_ONLY and self.clock == "lockstep":
                real = f"users[{i}].device.driver: {u.device.driver!r} is a real device"
                raise ConfigError(f"{real}: it takes clock realtime, not lockstep")
        return self

    @model_validator(mode="after")
    def _stale_policy_of_the_scheme(self):
        allowed = getattr(schemes.get(self.scheme), "stale_policies", None)
        if allowed is not None and self.network.stale not in allowed:
            takes = " or ".join(map(repr, allowed))
            raise ConfigError(f"network.stale: scheme {self.scheme!r} takes {takes}, got {self.network.stale!r}")
        return self

    @model_validator(mode="after")
    def _links_in_range(self):
        n = len(self.users)
        for where, entries in (("network.links", self.network.links), ("network.schedule", self.network.schedule)):
            for i, e in enumerate(entries):
                for end in ("src", "dst"):
                    v = getattr(e, end)
                    if v is not None and v >= n:
                        raise ConfigError(f"{where}[{i}].{end}: must be < {n} (number of users), got {v}")
                if e.src is not None and e.src == e.dst:
                    raise ConfigError(f"{where}[{i}]: src and dst must differ, got {e.src}")
        if self.duration_s * self.rate_hz < 1:
            raise ConfigError(
                f"duration_s: must give at least one step at rate_hz={self.rate_hz}, got {self.duration_s}"
            )
        check_users(self.users, self.duration_s, self.rate_hz)
        check_hosts(self)
        self.security.mode = check_security(self)
        return self
