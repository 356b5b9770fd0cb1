"""Who takes part when: users who join late and leave early. Pure; the peer, the reference and the
stability analysis all use this one schedule.

From the resolved config, per site i: the join step J_i = round(join_s · rate_hz) (0: present
from the start) and the leave step L_i = round(leave_s · rate_hz) (no leave_s: :data:`NEVER`).
Row k is the state at time k·T; update k runs from (k − 1)·T to k·T.

* **States.** Site i has a state at rows J_i ≤ k ≤ L_i. A joiner's row J_i is its initial
  state, set at step J_i by :func:`join_state`: its device at its x0_m at rest, its copy at the
  mean (position and velocity) of the newest states it holds at step J_i of the sites that
  perform update J_i (a state transfer, not a jump to the origin). A leaver's last row is L_i,
  its state at t = leave_s. Outside its rows a site has no state (NaN in a trace) and
  publishes nothing.
* **Updates.** Site i performs update k (the one producing row k) iff J_i < k ≤ L_i. So every
  change takes effect with the update that starts at the event's time: a join at update
  J_i + 1 (from t = join_s), a leave at update L_i + 1 (from t = leave_s); both are the
  event's step round(t·rate_hz) seen from the state it produces.
* **Coordination.** At update k site r couples to the other sites performing update k that it
  *holds* (:func:`held`): one present from step 0 always (before its first message arrives, the
  known initial state, step −1, as at the start of every run); a joiner from its first state
  usable at r (its row J at update J + d for a d-step link, so at once, J + 1, with the default
  one-step delay; until then r coordinates with the others). Averaged: the mean of the coupled
  others, gain 1; traditional: gain = their count; with none, no coordination force.
* **Masses.** From update k every copy is m_O / N_live(k), N_live(k) the sites performing update
  k; velocities are kept (a leave or join changes the copies' momentum, not their speed).
* **Unplanned leaves** (a peer that died): ``drops[(r, j)] = F``: viewer r stops counting j
  from update F on (mass and coordination), its own view only; the survivors each record
  their F (docs/scenarios.md). Every planned change is the same step for every site.

"""

from __future__ import annotations

from bisect import bisect_right
from typing import Any, Mapping, NamedTuple, Sequence

from haptic_coop.peer.model.couplers import neighbour_mean

NEVER = 1 << 62  # a leave step past any run: the site stays

JOIN, UPDATE, IDLE = "join", "update", "idle"


def event_step(t_s: float, rate_hz: float) -> int:
    """The step of an event at ``t_s`` [s]: round(t_s · rate_hz) (Python's round, half to even)."""
    return int(round(float(t_s) * float(rate_hz)))


class View(NamedTuple):
    """What one site does at one step, and whom it takes states from (ascending sender order)."""

    kind: str  # JOIN (sets its initial state), UPDATE (steps), IDLE (nothing: not joined yet, or left)
    senders: tuple[int, ...]  # the other sites performing this update, as this site sees them
    n_live: int  # N_live: the sites performing this update as it sees them, itself included when it does


class Phase(NamedTuple):
    """Updates start … end−1 (end exclusive) with one set of live sites (the planned schedule):
    from t = (start − 1)·T to (end − 1)·T."""

    start: int
    end: int
    live: tuple[int, ...]


class Membership:
    """The schedule of a run: ``joins`` J_i, ``leaves`` L_i (NEVER: stays), unplanned ``drops`` {(viewer, site): F}."""

    def __init__(self, joins: Sequence[int], leaves: Sequence[int], drops: Mapping[tuple[int, int], int] | None = None):
        self.joins = tuple(int(j) for j in joins)
        self.leaves = tuple(int(v) for v in leaves)
        self.n = len(self.joins)
        self.drops = {(int(r), int(s)): int(f) for (r, s), f in (drops or {}).items()}
        # A join matters at its row (the joiner's own view) and the update after; a leave at the update after it.
        changes = {c for j in self.joins if 0 < j < NEVER - 1 for c in (j, j + 1)} | self.changes()
        self._events = [
            sorted(changes | {f for (r, _), f in self.drops.items() if r == viewer}) for viewer in range(self.n)
        ]

    @property
    def trivial(self) -> bool:
        """Everyone from step 0 to the end, nobody dropped: the schedule of a run without membership changes."""
        return not self.drops and all(j == 0 for j in self.joins) and all(v == NEVER for v in self.leaves)

    def with_drops(self, drops: Mapping[tuple[int, int], int]) -> Membership:
        return Membership(self.joins, self.leaves, {**self.drops, **drops})

    def has_state(self, i: int, k: int) -> bool:
        return self.joins[i] <= k <= self.leaves[i]

    def performs(self, i: int, k: int) -> bool:
        return self.joins[i] < k <= self.leaves[i]

    def late(self, i: int) -> bool:
        """Site i joins after step 0: until its first state arrives, a receiver holds nothing of it."""
        return self.joins[i] > 0

    def view(self, viewer: int, k: int) -> View:
        """What ``viewer`` does at step k ≥ 1 and whom it takes states from."""
        kind = JOIN if k == self.joins[viewer] else UPDATE if self.joins[viewer] < k <= self.leaves[viewer] else IDLE
        senders = tuple(
            s
            for s in range(self.n)
            if s != viewer and self.joins[s] < k <= self.leaves[s] and k < self.drops.get((viewer, s), NEVER)
        )
        return View(kind, senders, len(senders) + (kind == UPDATE))

    def next_change(self, viewer: int, k: int) -> int:
        """The first step after k at which ``viewer``'s :meth:`view` may differ (NEVER if none)."""
        events = self._events[viewer]
        i = bisect_right(events, k)
        return events[i] if i < len(events) else NEVER

    def finished(self, viewer: int, k: int) -> bool:
        """``viewer`` has left before update k: nothing more to do in this run."""
        return k > self.leaves[viewer]

    def phases(self, n_steps: int) -> list[Phase]:
        """The planned schedule (drops ignored) over updates 1 … n_steps, one entry per live set."""
        cuts = sorted({1, *(c for c in self.changes() if c <= n_steps)})
        out: list[Phase] = []
        for a, b in zip(cuts, [*cuts[1:], n_steps + 1], strict=True):
            live = tuple(i for i in range(self.n) if self.performs(i, a))
            if out and out[-1].live == live:
                out[-1] = Phase(out[-1].start, b, live)
            else:
                out.append(Phase(a, b, live))
        return out

    def changes(self) -> set[int]:
        """Every update at which the planned set of updating sites changes (J_i + 1, L_i + 1)."""
        return {j + 1 for j in self.joins if 0 < j < NEVER - 1} | {lv + 1 for lv in self.leaves if lv < NEVER}


def membership(cfg: Mapping[str, Any], drops: Mapping[tuple[int, int], int] | None = None) -> Membership:
    """The schedule of a resolved config (``users[i].join_s``, ``users[i].leave_s``), with unplanned ``drops``."""
    rate = float(cfg["rate_hz"])
    users = list(cfg["users"])
    joins = [event_step(u.get("join_s") or 0.0, rate) for u in users]
    leaves = [NEVER if u.get("leave_s") is None else event_step(u["leave_s"], rate) for u in users]
    return Membership(joins, leaves, drops)


def constant(n_users: int, live: Sequence[int]) -> Membership:
    """Sites ``live`` present for the whole run, the others never (one phase, on its own)."""
    return Membership([0 if i in live else NEVER - 1 for i in range(n_users)], [NEVER] * n_users)


def held(late: bool, step: int) -> bool:
    """A receiver holds a sender's state: always for one present from step 0 (step −1: its known
    initial state), from its first message (step ≥ 0) for one that joined late."""
    return step >= 0 or not late


def join_state(x0_device: float, xs: Sequence[float], vs: Sequence[float], x0_copy: float):
    """(x_HD, ẋ_HD, x_O, ẋ_O) of a joiner: device at x0_device at rest, copy at the mean of the held
    states ``xs``, ``vs`` (summed in sender order, as peer.model.couplers.neighbour_mean); with none
    held, the copy at ``x0_copy`` (svo.x0_m) at rest."""
    if not xs:
        return float(x0_device), 0.0, float(x0_copy), 0.0
    return float(x0_device), 0.0, neighbour_mean(xs), neighbour_mean(vs)


def notes(phases: Sequence[Phase], rate_hz: float) -> list[str]:
    """One line per phase with fewer than 2 live sites: nothing is coordinated there, the run goes on."""
    out = []
    for ph in phases:
        when = f"updates {ph.start}–{ph.end - 1} ({(ph.start - 1) / rate_hz:g}–{(ph.end - 1) / rate_hz:g} s)"
        if len(ph.live) == 1:
            out.append(f"{when}: user {ph.live[0]} alone, not coordinated (one free site)")
        elif not ph.live:
            out.append(f"{when}: no user live, nothing moves")
    return out
