"""``wave``: passive wave coordination. Each site couples its copy to a local wave junction, and the
junction talks to every other site through one wave line each (Niemeyer & Slotine, IJRR 2004;
wave-based shared virtual objects: Rakhsha & Constantinescu, HAPTICS 2012/2014).

Per site, per update (the state before it, the waves received at it):

    b_l = b / c  (``coordination.wave_lines: split``, default) or b (``each``); c lines held
    a_j = (1 − α) · u_ji                 line j→i's wave if a new one is usable, else 0 (lost = zero)
          [+ √(b_l/2) · λ · (x_Jj − x_J)  with the drift correction λ > 0]
    ẋ_J = (K_T (x_O − x_J) + B_T ẋ_O + √(2 b_l) Σ_j a_j) / (c b_l + B_T)
    F_T = K_T (x_O − x_J) + B_T (ẋ_O − ẋ_J)          (on the copy, as every scheme's F_T)
    u_ij = √(2 b_l) ẋ_J − ā − [(1 − ε) d_j + ε d_j(k−1)],  d_j = a_j − ā,  ā = mean of the a_j
    x_J ← x_J + T ẋ_J

The junction (x_J, massless) balances the coupler against its lines. Each line port obeys
F_l = √(2 b_l) a − b_l ẋ_J on the junction, so the power the junction sends into the line,
−F_l ẋ_J, is (u² − a²)/2 at every sample (u, a the line's out- and incoming waves [√W]) when
ε = 0. A line delivers each wave sample at most once: a receiver uses a sample only if it is
newer than the last it used (a held, lost, superseded or reordered one counts as zero), so a
line hands out at most the energy put in, for any delay, jitter or loss (:func:`ledger`).

Choices (docs/schemes.md says why, with the measurements):

* ``split`` by default: the junction's total impedance c·b_l is b whatever N, the wave analogue
  of averaging (the coupling a copy feels does not grow with N).
* ``coordination.wave_absorption`` ε (default 0.5): waves whose deviations from their mean cancel
  nothing at a junction (ẋ_J depends on Σa only) would be reflected whole and circulate through
  the lines for ever (eigenvalues on the unit circle: passive, but only marginally stable). They
  are reflected through R(z) = −[(1 − ε) + ε z⁻¹], |R| ≤ 1 with equality at DC only: everything
  but a static force pattern loses energy, and a static force still goes through the lines.
* ``coordination.wave_attenuation`` α (default 0): each line passes (1 − α) of every wave. Also
  damps those modes, but a lossy line holds no static force: users whose forces do not cancel
  at each site then drift apart at a constant speed.
* Drift: wave lines carry velocity and force, not position, so every site's position is free (N
  eigenvalues at exactly 1) and copies settle apart after losses. ``coordination.wave_drift_gain``
  λ [1/s] (default 0, off) adds the remote junction's position error as a velocity command to
  each incoming wave (the position correction of wave teleoperation): it removes the drift at the
  price of passivity; the stability analysis decides it exactly.

A message carries, per receiver j, the pair (u_ij [√W], x_J [m]); the sender's own pair is
(0, x_J). Lines that do not exist (a joiner not heard from yet) carry 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Mapping, NamedTuple, Sequence

import numpy as np

from haptic_coop.peer.model.dynamics import SiteState, StepForces, step
from haptic_coop.peer.model.membership import NEVER, join_state
from haptic_coop.peer.model.params import SiteParams

WAVE_LINES = ("split", "each")  # b_l = b / c (the junction's impedance stays b), or b on every line


class WaveParams(NamedTuple):
    """The wave terms of one site, from the config's coordination section."""

    impedance: float  # b [N·s/m], the junction's total (split) or every line's (each)
    split: bool  # b_l = b / c
    absorption: float  # ε: the junction's reflection of the waves' deviation from their mean
    transmission: float  # 1 − α: the fraction of a wave a line passes
    drift_gain: float  # λ [1/s], the junctions' position error as a velocity command (0: off)


class WaveNode(NamedTuple):
    """A site's junction and line ends. ``last[s]``: the step of sender s's newest wave used (-1:
    none); ``dev[s]``: the deviation a_s − mean(a) of line s at the last update; ``out``: the
    message after the last update (a pair per receiver, 2·N floats)."""

    x_junction: float  # x_J [m]
    last: tuple[int, ...]
    dev: tuple[float, ...]
    out: tuple[float, ...]


def wave_params(cfg: Mapping[str, Any]) -> WaveParams:
    """The wave terms of a resolved config (its coordination section; the defaults are the schema's)."""
    c = cfg["coordination"]
    return WaveParams(
        impedance=float(c["wave_impedance"]),
        split=c["wave_lines"] == "split",
        absorption=float(c["wave_absorption"]),
        transmission=1.0 - float(c["wave_attenuation"]),
        drift_gain=float(c["wave_drift_gain"]),
    )


def line_impedance(w: WaveParams, lines: int) -> float:
    """b_l [N·s/m] of each of a junction's ``lines`` lines: b / c (split) or b (each)."""
    return w.impedance / lines if w.split else w.impedance


def junction(p: SiteParams, b_line: float, state: SiteState, x_j: float, waves: Sequence):
    """ẋ_J [m/s] of a junction at x_J with c = len(waves) lines of impedance ``b_line``, ``waves``
    the incoming a_j as the junction takes them (:func:`incoming`).

    Only + - * / and one square root of a constant: floats, or arrays of probes (the linear model)."""
    k_t, b_t = p.coordination_stiffness, p.coordination_damping
    total = k_t * (state.x_copy - x_j) + b_t * state.v_copy
    root = math.sqrt(2.0 * b_line)
    for a in waves:
        total = total + root * a
    return total / (len(waves) * b_line + b_t)


def incoming(w: WaveParams, b_line: float, x_j, fresh: Sequence, positions: Sequence) -> list:
    """The waves a junction at x_J takes in: (1 − α)·u of each line's new wave (0 where none is new),
    plus, with the drift gain λ, √(b_l/2)·λ·(x_Jj − x_J): the remote junction's position error as
    a velocity command (what a wave of velocity λ(x_Jj − x_J) carries), reflected back like the
    rest, so no static offset between junctions can hold (not passive: the analysis decides it)."""
    t = w.transmission
    if not w.drift_gain:
        return [t * u for u in fresh]
    c = math.sqrt(b_line / 2.0) * w.drift_gain
    return [t * u + c * (x - x_j) for u, x in zip(fresh, positions, strict=True)]


def reflected(w: WaveParams, v_j, b_line: float, incoming: Sequence, dev_before: Sequence):
    """(the waves sent back, the deviations now) of a junction moving at ẋ_J with ``incoming`` waves.

    u_j = √(2 b_l) ẋ_J − ā − [(1 − ε) d_j + ε d_j(k−1)], d_j = a_j − ā, ā their mean: the common
    part is the junction's own reflection (lossless); the deviations, which the junction cannot
    feel (ẋ_J depends on Σa only), are reflected through R(z) = −[(1 − ε) + ε z⁻¹], |R| ≤ 1 with 1
    at DC only: a static force pattern goes through unchanged, everything else loses energy."""
    c = len(incoming)
    mean = incoming[0]
    for a in incoming[1:]:
        mean = mean + a
    mean = mean / c
    r = math.sqrt(2.0 * b_line)
    eps = w.absorption
    dev = [a - mean for a in incoming]
    out = [r * v_j - mean - ((1.0 - eps) * d + eps * d0) for d, d0 in zip(dev, dev_before, strict=True)]
    return out, dev


@dataclass(frozen=True)
class Wave:
    """The ``wave`` scheme (module docstring)."""

    name: str = "wave"
    symbol: str = "W_N"
    description: str = "each copy coupled to a local wave junction, one passive wave line to every other site"
    vectorized: ClassVar[bool] = False
    stateful: ClassVar[bool] = True  # a node beyond the site state (the junction and the line ends)
    per_receiver: ClassVar[bool] = True  # a message holds one pair per receiver
    message_fields: ClassVar[tuple[str, ...]] = ("wave", "x_junction")
    node_fields: ClassVar[tuple[str, ...]] = ("x_junction",)  # the node's linear state
    stale_policies: ClassVar[tuple[str, ...]] = ("hold",)  # waves are used once; positions are held

    def coordination_gain(self, n_coupled: int) -> float:
        """1: K_T, B_T couple the copy to its junction as given."""
        return 1.0 if n_coupled > 0 else 0.0

    # ------------------------------------------------------------ a node's life

    def terms(self, cfg: Mapping[str, Any]) -> WaveParams:
        """The scheme's parameters from a resolved config (the coordination section's wave keys)."""
        return wave_params(cfg)

    def start(self, cfg: Mapping[str, Any], index: int, n_users: int, x_copy: float) -> WaveNode:
        """The node at step 0: the junction at the copy, no wave used yet, no wave sent."""
        return WaveNode(x_copy, (-1,) * n_users, (0.0,) * n_users, _message(n_users, x_copy, {}))

    def step(
        self,
        p: SiteParams,
        w: WaveParams,
        state: SiteState,
        node: WaveNode,
        senders: Sequence[int],
        steps: Sequence[int],
        waves: Sequence[float],
        positions: Sequence[float],
        drive,
        integrator: str,
    ) -> tuple[SiteState, WaveNode, StepForces]:
        """One update from what was taken of ``senders`` (ascending): per sender the step of the newest
        message held, its wave to this site and its junction position. Returns the new state, node
        and forces."""
        n = len(node.last)
        if not senders:  # no line: the junction follows the copy, no coordination force
            new, forces = step(p, state, state.x_copy, state.v_copy, drive, integrator)
            return new, WaveNode(new.x_copy, node.last, (0.0,) * n, _message(n, new.x_copy, {})), forces
        last = list(node.last)
        fresh = []
        for s, m, u in zip(senders, steps, waves, strict=True):
            if m > last[s]:  # a sample not used before
                fresh.append(u)
                last[s] = m
            else:
                fresh.append(0.0)
        x_j = node.x_junction
        b_line = line_impedance(w, len(senders))
        taken = incoming(w, b_line, x_j, fresh, positions)
        v_j = junction(p, b_line, state, x_j, taken)
        new, forces = step(p, state, x_j, v_j, drive, integrator)
        waves, dev = reflected(w, v_j, b_line, taken, [node.dev[s] for s in senders])
        x_j = x_j + p.timestep * v_j
        deviations = [0.0] * n
        for s, d in zip(senders, dev, strict=True):
            deviations[s] = d
        out = dict(zip(senders, waves, strict=True))
        return new, WaveNode(x_j, tuple(last), tuple(deviations), _message(n, x_j, out)), forces

    def join(self, x0_device: float, x0_copy: float, xs: Sequence[float], vs: Sequence[float]) -> SiteState:
        """A joiner's first state: its device at rest at ``x0_device``, its copy at rest at the mean of
        the junction positions it holds (``vs``: the second field of each pair), at svo.x0_m if none."""
        return SiteState(*join_state(x0_device, vs, [0.0] * len(vs), x0_copy))

    def join_node(self, node: WaveNode, state: SiteState, senders: Sequence[int], steps: Sequence[int]) -> WaveNode:
        """The joiner's node: the junction at its copy; the messages it joined from are used up."""
        last = list(node.last)
        for s, m in zip(senders, steps, strict=True):
            last[s] = max(last[s], m)
        n = len(last)
        return WaveNode(state.x_copy, tuple(last), (0.0,) * n, _message(n, state.x_copy, {}))

    def message(self, state: SiteState, node: WaveNode) -> tuple[float, ...]:
        return node.out

    def outputs(self, cfg: Mapping[str, Any], trace: Any, usable: Callable[[int, int], np.ndarray]) -> dict[str, Any]:
        """What this scheme adds to a run's summary and a simulation's output: ``energy`` (:func:`ledger`)."""
        return {"energy": ledger(cfg, trace, usable)}

    # ------------------------------------------------------------ the linear model (probing)

    def linear_node(self, n_users: int) -> int:
        """How many floats the node's linear state has: x_J, then the deviation of each line (by sender)."""
        return 1 + n_users

    def linear_step(
        self, p: SiteParams, w: WaveParams, state: SiteState, node: Sequence, received: Sequence, integrator
    ):
        """The update with every line's wave new (constant delays, no loss): ``node`` as
        :meth:`linear_node` says, ``received`` one (sender, u, x_J) per other site in sender order.
        Returns (state, node, the pair sent to each of them): :meth:`step`'s arithmetic, on probes."""
        if not received:  # alone (a phase with one live site): no line, the junction follows the copy
            new, _ = step(p, state, state.x_copy, state.v_copy, 0.0 * state.x_copy, integrator)
            return new, (new.x_copy, *([0.0 * new.x_copy] * (len(node) - 1))), []
        x_j = node[0]
        b_line = line_impedance(w, len(received))
        taken = incoming(w, b_line, x_j, [u for _, u, _ in received], [x for _, _, x in received])
        v_j = junction(p, b_line, state, x_j, taken)
        new, _ = step(p, state, x_j, v_j, 0.0 * x_j, integrator)
        waves, dev = reflected(w, v_j, b_line, taken, [node[1 + s] for s, _, _ in received])
        x_j = x_j + p.timestep * v_j
        deviations = [0.0 * x_j] * (len(node) - 1)  # as step(): a line not held has no deviation
        for (s, _, _), d in zip(received, dev, strict=True):
            deviations[s] = d
        return new, (x_j, *deviations), [(u, x_j) for u in waves]

    def linear_fields(self, w: WaveParams) -> int:
        """How many fields of a message the linear model carries through the delay line: the wave,
        and the junction position only where it is used (λ > 0)."""
        return 2 if w.drift_gain else 1

    def free_modes(self, w: WaveParams, n_users: int, anchored: int) -> int:
        """How many eigenvalues at exactly 1 the linear model has (the modes this scheme leaves free),
        ``anchored`` of the ``n_users`` sites held by a hand's spring. Positions: every site's not
        held by a hand, on its own (lines carry no position), or with λ > 0 only the whole group's
        (and none under a hand). Static line forces, with lossless lines (α = 0): every pattern of
        constant forces in the L = N(N−1)/2 lines that balances at each junction whose site cannot
        take a static force (no hand) holds at rest, bounded, a prestress of the lines: L minus
        the rank of those balances, N − 1 with no hand (their sum is the whole group's, always
        balanced), N − a with a ≥ 1 hands. So (N−1)(N−2)/2 without hands. With λ > 0 a force a hand
        takes moves its site, which the position correction then sees: only the patterns that
        balance at every junction stay, (N−1)(N−2)/2 whatever the hands."""
        if w.drift_gain:
            positions = 1 if anchored == 0 else 0
        else:
            positions = n_users - anchored
        lines = n_users * (n_users - 1) // 2
        balances = n_users - 1 if w.drift_gain else n_users - max(anchored, 1)
        stress = lines - balances if w.transmission == 1.0 and n_users > 1 else 0
        return positions + stress


def ledger(cfg: Mapping[str, Any], trace: Any, usable: Callable[[int, int], np.ndarray]) -> dict[str, Any]:
    """The energy of every directed line s→r over a run [J], from its trace (``sent``: the waves,
    ``used_step``: which message each update took, ``live``) and the seeded shim (``usable(s, r)``:
    per message of the run the first update that may use it, ≥ 2^62 for a lost one: what was
    still in flight at the end):

    * ``energy_in_j``: T/2 · Σ u² of every wave s sent r;
    * ``energy_out_j``: T/2 · Σ ((1 − α)·u)² of the waves r used, each once (a join consumes its
      messages without using their waves);
    * ``stored_j``: T/2 · Σ u² of the waves sent, not lost, still usable only after the last update;
    * ``generated_j`` = out + stored − in: ≤ 0 up to rounding for any delay, jitter or loss, since
      a line hands each sample out at most once (the junctions' rule, :meth:`Wave.step`; the drift
      correction injects its energy at the junction, not in the line); what is below 0 was lost,
      superseded or attenuated. ``passive`` says the lines' balance holds; on a diverged run (a
      non-finite wave) it is False and the sums are None.

    Returns {"lines": [{src, dst, energy_in_j, energy_out_j, stored_j, generated_j}, …],
    "generated_j": the sum, "generated_max_j": the largest line's, "rounding_j": the tolerance
    (1e-12 of the energy in), "passive": every line's generated ≤ its tolerance}."""
    n = trace.sent.shape[1]
    rows = trace.sent.shape[0]
    n_steps = rows - 1
    half_t = 0.5 / float(cfg["rate_hz"])
    t = wave_params(cfg).transmission
    lines, total, worst, largest, tolerance, finite = [], 0.0, -math.inf, -math.inf, 0.0, True
    for s in range(n):
        for r in range(n):
            if s == r:
                continue
            # no state (not joined yet, left): nothing sent; a NaN or inf of a live sender: diverged
            u = np.where(trace.live[:, s], trace.sent[:, s, r], 0.0)
            with np.errstate(over="ignore", invalid="ignore"):
                energy = half_t * u * u
            e_in = float(np.sum(energy))
            used = trace.used_step[:, r, s]
            joined = np.flatnonzero(trace.live[:, r])
            first = int(joined[0]) if joined.size else rows
            taken = np.maximum.accumulate(np.where(used >= 0, used, -1))
            fresh = np.flatnonzero((taken > np.concatenate([[-1], taken[:-1]])) & (used >= 0))
            fresh = fresh[fresh != first] if first > 0 else fresh
            e_out = float(np.sum(t * t * energy[used[fresh]]))
            last = int(taken[-1])
            steps = usable(s, r)[:rows]
            flight = (np.arange(rows) > last) & (steps > n_steps) & (steps < NEVER)
            stored = float(np.sum(energy[flight]))
            generated = e_out + stored - e_in
            tol = 1e-12 * max(e_in, 1e-300)
            line = {"src": s, "dst": r, "energy_in_j": e_in, "energy_out_j": e_out, "stored_j": stored}
            line["generated_j"] = generated
            finite = finite and all(math.isfinite(v) for v in (e_in, e_out, stored))
            lines.append({k: v if not isinstance(v, float) or math.isfinite(v) else None for k, v in line.items()})
            total += generated
            worst = max(worst, generated - tol)
            largest = max(largest, generated)
            tolerance += tol
    # A diverged run's waves overflow: no balance to report, and nothing is shown passive.
    return {
        "lines": lines,
        "generated_j": total if finite else None,
        "generated_max_j": (largest if lines else 0.0) if finite else None,
        "rounding_j": tolerance if finite else None,
        "passive": finite and worst <= 0.0,
    }


def _message(n_users: int, x_j: float, out: Mapping[int, float]) -> tuple[float, ...]:
    values: list[float] = []
    for j in range(n_users):
        values.append(out.get(j, 0.0))
        values.append(x_j)
    return tuple(values)


SCHEME = Wave()
