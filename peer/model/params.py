"""Physical parameters of one user site, resolved from a validated config.

The config reaches this module as a plain dict (``Config.model_dump()`` in the
orchestrator, JSON in a peer process), so the peer never imports the orchestrator's
validation layer. Units are SI throughout: kg, N/m, N·s/m, N, m, s.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Mapping

import numpy as np

# How a site's updates are paced: the process's business, listed here with the config's other enumerations.
CLOCKS = ("realtime", "lockstep")
# What a node of a run is: a user site (a device and its SVO copy), or a scheme's server (its
# ``servers`` count: ``centralized``), listed after the users in the resolved ``users``.
USER, SERVER = "user", "server"
ROLES = (USER, SERVER)
# A user's device: the model's simulated one (m_HD, b_HD), or a driver's (peer.device): then
# its position and velocity are read each update, not integrated.
DEVICE_MODEL = "model"


@dataclass(frozen=True, slots=True)
class SiteParams:
    """Everything one site's step needs; fields are floats, or arrays of shape (N,) when stacked.

    The coordination gains are already scaled by the scheme (see :func:`coordination_gain`),
    so the step code has one coupler law for every mean-coupled scheme. What drives the device each
    update (a force, or a hand's target) is not here but an argument of the step
    (peer.model.profiles). Stacked, ``hand`` is True or False when every site agrees and a
    bool array of shape (N,) otherwise.
    """

    device_mass: float  # m_HD   [kg]
    device_damping: float  # b_HD   [N·s/m]
    copy_mass: float  # m_Oi = m_O / N   [kg]
    svo_damping: float  # b_Oi = b_O (inherited by every copy)   [N·s/m]
    coupling_stiffness: float  # K_VC   [N/m]
    coupling_damping: float  # B_VC   [N·s/m]
    coordination_stiffness: float  # g·K_T  [N/m], g from the scheme
    coordination_damping: float  # g·B_T  [N·s/m]
    hand_stiffness: float  # K_h [N/m]: the hand's spring toward its target (0 for a force user)
    hand_damping: float  # B_h [N·s/m]: the hand's damper (0 for a force user)
    hand: Any  # True: the drive is a hand target x_t (F_h = K_h (x_t − x_HD) − B_h ẋ_HD); False: the drive is F_h
    timestep: float  # T = 1 / rate_hz   [s]


def coordination_gain(scheme: str, n_users: int) -> float:
    """Gain multiplier g of the coordination coupler at one site of N coupled users (the scheme's
    law: peer.model.schemes)."""
    if n_users < 2:
        raise ValueError(f"need at least 2 users, got {n_users}")
    return gain_for(scheme, n_users - 1)


def gain_for(scheme: str, n_coupled: int) -> float:
    """g for a site coupled to ``n_coupled`` other copies under ``scheme``; 0 when alone."""
    from haptic_coop.peer.model import schemes  # (the schemes' modules import this one)

    return schemes.get(scheme).coordination_gain(n_coupled)


def n_steps(cfg: Mapping[str, Any]) -> int:
    """Number of updates in a run: round(duration_s · rate_hz). States are 0 … n_steps."""
    return int(round(float(cfg["duration_s"]) * float(cfg["rate_hz"])))


def users_of(cfg: Mapping[str, Any]) -> list[dict]:
    """The explicit per-node list of a resolved config (``users`` is always a list there): every
    user, then the scheme's server nodes if it has any (``role: server``; a node's index is its
    place here, as peer process, trace column and link end)."""
    return list(cfg["users"])


def is_server(node: Mapping[str, Any]) -> bool:
    """Whether a resolved ``users`` entry is a scheme's server node (no device, no copy of its own)."""
    return node.get("role", USER) == SERVER


def human_indices(cfg: Mapping[str, Any]) -> list[int]:
    """The indices of the users (the nodes with a device): whose copies (or views) Δ is taken over."""
    return [i for i, u in enumerate(users_of(cfg)) if not is_server(u)]


def device_driver(node: Mapping[str, Any]) -> str:
    """The driver of a resolved ``users`` entry's device (:data:`DEVICE_MODEL`: the simulated one)."""
    return (node.get("device") or {}).get("driver") or DEVICE_MODEL


def device_indices(cfg: Mapping[str, Any]) -> list[int]:
    """The users whose device is read from a driver (peer.device), not simulated: their device
    position and velocity at update k are an input of the model (the trace's row k)."""
    return [i for i, u in enumerate(users_of(cfg)) if device_driver(u) != DEVICE_MODEL]


def server_indices(cfg: Mapping[str, Any]) -> list[int]:
    """The indices of the scheme's server nodes (after the users; none for a peer-to-peer scheme)."""
    return [i for i, u in enumerate(users_of(cfg)) if is_server(u)]


def site_params(
    cfg: Mapping[str, Any], index: int, n_live: int | None = None, n_coupled: int | None = None
) -> SiteParams:
    """Parameters of site ``index`` (0-based) from a resolved config dict.

    Per-user ``device`` / ``coupling`` entries override the config-wide defaults.
    ``n_live``: the live copies the SVO mass is split over (m_Oi = m_O / n_live; default:
    every user); ``n_coupled``: the other copies this site coordinates with (default
    n_live − 1), which sets the scheme's coordination gain (see :func:`gain_for`).
    """
    users = users_of(cfg)
    n = len(users) if n_live is None else int(n_live)
    coupled = n - 1 if n_coupled is None else int(n_coupled)
    user = users[index]
    device = {**cfg["device"], **_given(user.get("device"))}
    coupling = {**cfg["coupling"], **_given(user.get("coupling"))}
    hand = user.get("hand")
    g = gain_for(cfg["scheme"], coupled)
    return SiteParams(
        device_mass=float(device["mass_kg"]),
        device_damping=float(device["damping"]),
        copy_mass=float(cfg["svo"]["mass_kg"]) / n,
        svo_damping=float(cfg["svo"]["damping"]),
        coupling_stiffness=float(coupling["stiffness"]),
        coupling_damping=float(coupling["damping"]),
        coordination_stiffness=g * float(cfg["coordination"]["stiffness"]),
        coordination_damping=g * float(cfg["coordination"]["damping"]),
        hand_stiffness=float(hand["stiffness"]) if hand else 0.0,
        hand_damping=float(hand["damping"]) if hand else 0.0,
        hand=hand is not None,
        timestep=1.0 / float(cfg["rate_hz"]),
    )


def _given(override: Mapping[str, Any] | None) -> dict[str, Any]:
    """The keys a per-user override sets (a resolved config holds the others as None)."""
    return {k: v for k, v in (override or {}).items() if v is not None}


def stacked_params(cfg: Mapping[str, Any], sites: list[SiteParams] | None = None) -> SiteParams:
    """All sites' parameters at once (``sites``, default every site's :func:`site_params`): every
    field an array of shape (N,), but ``hand`` a plain bool when all sites agree (class docstring)."""
    sites = [site_params(cfg, i) for i in range(len(users_of(cfg)))] if sites is None else sites
    arrays: dict[str, Any] = {f.name: np.array([getattr(s, f.name) for s in sites]) for f in fields(SiteParams)}
    hands = arrays["hand"]
    arrays["hand"] = bool(hands[0]) if bool(hands.all()) or not bool(hands.any()) else hands
    return SiteParams(**arrays)


def initial_state(cfg: Mapping[str, Any], index: int) -> tuple[float, float, float, float]:
    """(x_HD, ẋ_HD, x_O, ẋ_O) of site ``index`` at step 0: device at the user's x0_m, copy at svo.x0_m, all at rest.

    A user who joins later starts its copy from the others' (peer.model.membership.join_state).
    """
    user = users_of(cfg)[index]
    return float(user["x0_m"]), 0.0, float(cfg["svo"].get("x0_m", 0.0)), 0.0
