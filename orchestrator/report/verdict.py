"""A run's verdict: can its result be trusted? Every reason it cannot, named.

A run is ok only if every peer that did not fail ran every planned step (its stats say so
and its rows are there; a run stopped where its copies diverged, peer.model.divergence: every
step to there) and served its own trace, every trace carries the run's config
digest, nobody else answered for a peer, no claimant of an index was refused (a second
claimant, another config), no peer dropped a neighbour that did not fail (a forged
``ctl/gone``), a lockstep run equals the seeded reference exactly and a realtime run equals
its own replay exactly (the peers' arithmetic is the model's, so any difference means a
state that was not the model's came in).

Each problem is ``{"kind", "peer", "detail"}``; ``detail`` is a sentence for the error line.
Kinds: refused, intruder, no_trace, digest_mismatch, steps_missing, dropped_live_peer,
reference_mismatch, replay_mismatch.

Stragglers (lockstep): every peer measures how long it was blocked waiting for each
neighbour's state (``blocked_s`` in its trace). The share of a peer j is the mean, over
the other peers, of the fraction of their wall time they spent waiting for j; a straggler
is a peer whose share is at least :data:`STRAGGLER_SHARE` and :data:`STRAGGLER_RATIO` times
the median share of the others. A straggler does not make a result wrong: it is named.
"""

from __future__ import annotations

import statistics
from typing import Any, Mapping, Sequence

from haptic_coop.peer.model.membership import membership

STRAGGLER_SHARE = 0.3  # of the others' wall time spent waiting for one peer
# ... and this many times what the others are waited for (median). Waiting cascades: a peer
# blocked for the straggler cannot send either, so with N = 3 the next in the chain is waited
# for about half as long (median of the others ≈ a quarter of the straggler's share).
STRAGGLER_RATIO = 2.0


def _problem(kind: str, peer: int | None, detail: str) -> dict[str, Any]:
    return {"kind": kind, "peer": peer, "detail": detail}


def admission_problems(refused: Sequence[Mapping], intruders: Sequence[Mapping]) -> list[dict]:
    """A refused claimant of an index, a session answering for a peer it is not."""
    out = [
        _problem(
            "refused",
            r["index"],
            f"a claimant of index {r['index']} (pid {r['pid']} on {r['host']}) was refused: {r['reason']}",
        )
        for r in refused
    ]
    out += [
        _problem(
            "intruder",
            x["index"],
            f"session {x['zid'][:8]}… answered trace/{x['index']} but peer {x['index']} is session "
            f"{x['expected_zid'][:8]}… (its answer was ignored)",
        )
        for x in intruders
    ]
    return out


def peer_problems(
    results: Sequence, n_steps: int, digest: str, failed: Mapping[int, Any], last_rows: Sequence[int] | None = None
) -> list[dict]:
    """Per peer that did not fail: its own trace, the run's digest, every planned step (and its
    rows up to ``last_rows[i]``: n_steps, or its planned leave), no live peer dropped."""
    out = []
    for i, r in enumerate(results):
        if r is None or i in failed:
            continue
        st = r.stats
        steps = int(st.get("steps") or 0)
        last = n_steps if last_rows is None else last_rows[i]
        if "x_copy" in r.arrays and len(r.arrays["x_copy"]) - 1 < last:
            steps = min(steps, len(r.arrays["x_copy"]) - 1)  # the rows say less than the stats
        if st.get("from_rows_only"):
            out.append(_problem("no_trace", i, f"peer {i} did not serve its trace (only its rows to step {steps})"))
        elif st.get("config_digest") != digest:
            out.append(
                _problem(
                    "digest_mismatch",
                    i,
                    f"peer {i} ran config {str(st.get('config_digest'))[:12]}…, not the run's {digest[:12]}…",
                )
            )
        if steps < n_steps:
            out.append(_problem("steps_missing", i, f"peer {i} ran {steps} of {n_steps} planned steps"))
        for j in st.get("gone") or []:
            if j not in failed:
                out.append(_problem("dropped_live_peer", i, f"peer {i} dropped peer {j}, which did not fail"))
    return out


def model_problems(summary: Mapping[str, Any]) -> list[dict]:
    """Lockstep against the reference, realtime against its replay: exactly equal, or a problem."""
    if summary.get("failed_peers") or not summary.get("steps"):
        return []  # a failure is reported as such (exit 3); no steps: reported as missing steps
    lockstep = summary["clock"] == "lockstep"
    err = summary.get("reference_max_error_m" if lockstep else "replay_max_error_m")
    if err == 0.0:
        return []
    by = "an uncomputed amount" if err is None else f"{err:.3g} m"
    if lockstep:
        return [_problem("reference_mismatch", None, f"the lockstep result differs from the model by {by}")]
    return [_problem("replay_mismatch", None, f"the realtime result differs from its replay by {by}")]


def problems(
    summary: Mapping[str, Any],
    results: Sequence,
    *,
    digest: str,
    failed: Mapping[int, Any],
    refused: Sequence[Mapping] = (),
    intruders: Sequence[Mapping] = (),
) -> list[dict]:
    """Every reason the result of a run that started cannot be trusted (empty: it can)."""
    n_steps = int(summary["n_steps_planned"])
    if summary.get("diverged"):  # stopped where the copies diverged: the steps to there are the run
        n_steps = min(n_steps, int(summary["diverged"]["step"]))
    leaves = membership(summary["config"]).leaves if "config" in summary else [n_steps] * len(results)
    last_rows = [min(n_steps, leave) for leave in leaves]
    return (
        admission_problems(refused, intruders)
        + peer_problems(results, n_steps, digest, failed, last_rows)
        + model_problems(summary)
    )


def waited_shares(results: Sequence, n: int) -> list[float | None]:
    """Per peer j: the mean, over the other peers, of the fraction of their wall time spent
    blocked waiting for j's state; None where nobody measured it (realtime, no result)."""
    shares: list[list[float]] = [[] for _ in range(n)]
    for r in results:
        if r is None:
            continue
        blocked, wall = r.stats.get("blocked_s") or [], r.stats.get("wall_s") or 0.0
        if len(blocked) != n or wall <= 0:
            continue
        for j in range(n):
            if j != r.index:
                shares[j].append(float(blocked[j]) / float(wall))
    return [statistics.fmean(s) if s else None for s in shares]


def stragglers(shares: Sequence[float | None]) -> list[int]:
    """The peers the others waited for much longer than for the rest (module docstring)."""
    out = []
    for j, share in enumerate(shares):
        others = [s for k, s in enumerate(shares) if k != j and s is not None]
        if share is None or not others:
            continue
        if share >= STRAGGLER_SHARE and share >= STRAGGLER_RATIO * statistics.median(others):
            out.append(j)
    return out
