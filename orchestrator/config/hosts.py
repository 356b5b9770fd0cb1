"""The ``hosts`` section: where each user's peer runs, how it is started, the address it listens on.

``hosts`` is a list with one entry per user, in user order (entry i: user i's peer).
Without it every peer is a ``local`` subprocess listening on 127.0.0.1, as before. The
launchers themselves live in orchestrator.engine.launch; the orchestrator's own endpoints
(``zenoh.listen``, or derived from these addresses) in orchestrator.engine.endpoints.
"""

from __future__ import annotations

import ipaddress
import re
from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import Field, field_validator, model_validator

from haptic_coop.network.auth import LOOPBACK_SECURITY
from haptic_coop.orchestrator.config.errors import ConfigError
from haptic_coop.orchestrator.config.fields import _NoBool, _Strict
from haptic_coop.peer.model.params import SERVER

if TYPE_CHECKING:
    from haptic_coop.orchestrator.config.schema import Config

LAUNCHES = ("local", "netns", "ssh")  # how a peer is started; engine.launch has one launcher per name
DEFAULT_ADDRESS = "127.0.0.1"  # a local peer listens here unless its host says otherwise

_LABEL = r"[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
_HOSTNAME = re.compile(rf"(?=.{{1,253}}$){_LABEL}(\.{_LABEL})*")
_NETNS = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}")
# [user@]host as ssh takes it (an alias from ~/.ssh/config too); never starting with '-' (an option)
_DESTINATION = re.compile(r"([A-Za-z0-9_][A-Za-z0-9_.-]*@)?[A-Za-z0-9_\[][A-Za-z0-9_.:%\]-]*")

Port = Annotated[int, _NoBool, Field(ge=0, le=65535)]


def check_address(text: str) -> str:
    """An IP address (v4 or v6, no brackets) or a host name: what goes into ``tcp/<address>:<port>``."""
    try:
        return str(ipaddress.ip_address(text))
    except ValueError:
        pass
    if not _HOSTNAME.fullmatch(text):
        raise ValueError(f"must be an IP address or a host name, got {text!r}")
    return text


def is_loopback(address: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost`` (what only this machine reaches)."""
    if address == "localhost":
        return True
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:
        return False


def is_unspecified(address: str) -> bool:
    """True for 0.0.0.0 and :: (listen on every interface)."""
    try:
        return ipaddress.ip_address(address).is_unspecified
    except ValueError:
        return False


class SshConfig(_Strict):
    destination: str  # [user@]host, as ssh takes it (an alias of ~/.ssh/config too)
    options: list[str] = []  # ssh's own options, passed through before the destination, e.g. ["-p", "2222"]

    @field_validator("destination")
    @classmethod
    def _destination(cls, v: str) -> str:
        if not _DESTINATION.fullmatch(v):
            raise ValueError(f"must be [user@]host, got {v!r}")
        return v


class HostConfig(_Strict):
    """One user's host: ``launch`` says how its peer starts, ``address`` where it listens."""

    launch: Literal[LAUNCHES] = "local"  # type: ignore[valid-type]
    address: str | None = None  # the IP / host name its peer listens on; local default 127.0.0.1
    port: Port = 0  # its listen port; 0: any free port there (the kernel's choice)
    netns: str | None = None  # launch: netns: the network namespace (as `ip netns list` names it)
    ssh: SshConfig | None = None  # launch: ssh: how to reach the host
    python: str | None = None  # the interpreter there with haptic-coop installed (default: this one; ssh: python3)

    @field_validator("address")
    @classmethod
    def _address(cls, v: str | None) -> str | None:
        return None if v is None else check_address(v)

    @field_validator("netns")
    @classmethod
    def _netns(cls, v: str | None) -> str | None:
        if v is not None and not _NETNS.fullmatch(v):
            raise ValueError(f"must be a network namespace name ([A-Za-z0-9_.-], up to 64), got {v!r}")
        return v

    @model_validator(mode="after")
    def _launch_fields(self):
        if (self.launch == "netns") != (self.netns is not None):
            raise ValueError("netns: required with launch: netns, and only there")
        if (self.launch == "ssh") != (self.ssh is not None):
            raise ValueError("ssh: required with launch: ssh, and only there")
        if self.launch != "local":
            if self.address is None:
                raise ValueError(f"address: required with launch: {self.launch} (the address its peer listens on)")
            if is_unspecified(self.address) or is_loopback(self.address):
                raise ValueError(
                    f"address: must be an address the other hosts reach (launch: {self.launch}), got {self.address}"
                )
        if self.address is None:
            self.address = DEFAULT_ADDRESS
        return self


def check_hosts(cfg: Config) -> None:
    """Cross-section checks: one host per user; in the peer topology every peer must be reachable
    by the others (no loopback peer among remote ones); a given ``zenoh.listen`` must be reachable."""
    hosts = cfg.hosts
    if hosts is None:
        return
    n = len(cfg.users)
    if len(hosts) != n:
        servers = sum(u.role == SERVER for u in cfg.users)
        nodes = f"{n - servers} users and {servers} server, the server last" if servers else f"{n} users"
        raise ConfigError(f"hosts: one entry per {'node' if servers else 'user'} ({nodes}), got {len(hosts)}")
    remote = [i for i, h in enumerate(hosts) if h.launch != "local"]
    if not remote:
        return
    if cfg.zenoh.mode == "peer":
        for i, h in enumerate(hosts):
            if h.launch == "local" and is_loopback(str(h.address)):
                raise ConfigError(
                    f"hosts[{i}].address: peers on other hosts (hosts[{remote[0]}]) cannot reach a peer listening on "
                    f"{h.address}; give an address they reach, or zenoh.mode: client"
                )
    listen = cfg.zenoh.listen
    if listen and all(is_loopback(_endpoint_host(ep)) for ep in listen):
        raise ConfigError(
            f"zenoh.listen: hosts[{remote[0]}] ({hosts[remote[0]].launch}) cannot reach {listen}; "
            "give an address it reaches, or leave zenoh.listen unset (derived)"
        )


def check_security(cfg: Config) -> str:
    """The run's security mode: ``security.mode``, or derived (``tls`` once anything of the run is
    beyond the loopback); in ``tls`` mode every given Zenoh endpoint must be a ``tls/`` one."""
    mode, why = cfg.security.mode, ""
    if mode is None:
        beyond = [str(h.address) for h in cfg.hosts or [] if not is_loopback(str(h.address))]
        beyond += [ep for ep in [*(cfg.zenoh.listen or []), *cfg.zenoh.connect] if not is_loopback(_endpoint_host(ep))]
        mode = "tls" if beyond else LOOPBACK_SECURITY
        why = f" (derived: {beyond[0]} is beyond the loopback; or set security.mode: usrpwd)" if beyond else ""
    if mode == "tls":
        for where, eps in (("zenoh.listen", cfg.zenoh.listen or []), ("zenoh.connect", cfg.zenoh.connect)):
            for i, ep in enumerate(eps):
                if not ep.startswith("tls/"):
                    raise ConfigError(f"{where}[{i}]: security.mode tls takes tls/ endpoints, got {ep!r}{why}")
    return mode


def _endpoint_host(endpoint: str) -> str:
    """``tcp/10.0.0.1:7447`` → ``10.0.0.1``; ``tcp/[::1]:7447`` → ``::1``."""
    rest = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0]
    host = rest.rsplit(":", 1)[0] if ":" in rest else rest
    return host.strip("[]")
