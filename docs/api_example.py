# ---
# jupyter:
#   jupytext:
#     formats: py:percent
# ---

# %% [markdown]
# # The Python API, worked: the paper's Table I and the minimum SVO mass against N
#
# Everything here goes through `import haptic_coop` alone (no command line, no internal module).
# Run it as a script (`python docs/api_example.py`) or open it as a notebook (jupytext reads the
# `# %%` cells). It writes `api_example.json` (its numbers) and `boundary_vs_n.png` into
# `$HAPTIC_COOP_EXAMPLE_OUT` (default `runs/api_example`); tests/test_api_example.py runs it
# and checks every number against the command line's `--json` for the same configs.

# %%
import json
import math
import os
from pathlib import Path

import haptic_coop as hc

OUT = Path(os.environ.get("HAPTIC_COOP_EXAMPLE_OUT", "runs/api_example"))
OUT.mkdir(parents=True, exist_ok=True)
PAPER_CONFIGS = {"traditional": "three_users_trad", "averaged": "three_users_avg"}  # S_13, S_23
PAPER_TABLE_I = {"traditional": (0.142, [-0.0242, -0.0267, -0.0242]), "averaged": (0.076, [-0.0234, -0.0283, -0.0234])}

# %% [markdown]
# ## Table I: the lightest stable SVO at K_T = 2000 N/m
#
# The paper lowers the SVO mass m_O in 0.001 kg steps from 0.15 kg until the loop goes unstable.
# A sweep does that grid at once (the exact verdict, ρ < 1, at every point); `hc.stability`
# gives the exact boundary between grid points. The steady-state copy positions at the grid's
# minimum need a run long enough for the slowest mode (ρ^k, ρ close to 1 there) to die out.

# %%
masses = [round(0.150 - 0.001 * k, 3) for k in range(101)]  # 0.150, 0.149, …, 0.050 kg
table_i = {}
for scheme, name in PAPER_CONFIGS.items():
    cfg = hc.load_config(name)  # m_O = 0.15 kg, K_T = 2000 N/m, three users, T_d = 1 ms
    grid = hc.sweep(cfg, {"svo.mass_kg": masses}, method="eigen", jobs=1)
    first_unstable = next(i for i, row in enumerate(grid.rows) if not row["stable"])
    row = grid.rows[first_unstable - 1]  # the lightest stable mass before the first unstable one
    exact = hc.stability(cfg, "svo.mass_kg")
    settle_s = min(600, max(10, math.ceil(math.log(1e-2 / 1e-8) / -math.log(row["spectral_radius"]) / 1000)))
    settled = hc.simulate(hc.load_config(cfg, {"svo.mass_kg": row["svo.mass_kg"], "duration_s": settle_s}))
    table_i[scheme] = {
        "min_mass_kg": row["svo.mass_kg"],
        "exact_min_mass_kg": exact.value,
        "settle_s": settle_s,
        "positions_final_m": settled.positions_final_m.tolist(),
        "delta_final_m": settled.delta_final_m,
    }
    paper_mass, paper_positions = PAPER_TABLE_I[scheme]
    print(
        f"{scheme:12s} min m_O {row['svo.mass_kg']:.3f} kg (paper {paper_mass}), exact {exact.value:.4f} kg, "
        f"x_O = {', '.join(f'{x:.4f}' for x in settled.positions_final_m)} m "
        f"(paper {', '.join(f'{x:.4f}' for x in paper_positions)})"
    )

# %% [markdown]
# ## The exact minimum SVO mass against the number of users N
#
# One sweep over N and both schemes, with the exact boundary along `svo.mass_kg` at every point
# (`boundary=`). `jobs=None` uses every core; the rows come back in grid order whatever ran them.
# With the averaged scheme the minimum *copy* mass m_O/N does not grow with N.

# %%
ns = [2, 3, 4, 6, 8, 12, 16]
scaling = hc.sweep("scaling", {"users.count": ns, "scheme": ["traditional", "averaged"]}, boundary="svo.mass_kg")
frame = {
    scheme: [r["boundary"] for r in scaling.rows if r["scheme"] == scheme] for scheme in ("traditional", "averaged")
}
for n, trad, avg in zip(ns, frame["traditional"], frame["averaged"], strict=True):
    print(f"N = {n:2d}: traditional {trad:.4f} kg (copy {trad / n:.4f}), averaged {avg:.4f} kg (copy {avg / n:.4f})")

# %%
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

fig, (total, copy) = plt.subplots(1, 2, figsize=(9, 3.6), dpi=110, constrained_layout=True)
for scheme, marker in (("traditional", "o"), ("averaged", "s")):
    masses_n = frame[scheme]
    total.plot(ns, masses_n, marker=marker, label=scheme)
    copy.plot(ns, [m / n for m, n in zip(masses_n, ns, strict=True)], marker=marker, label=scheme)
total.set(xlabel="users N", ylabel="minimum stable m_O [kg]", title="SVO mass (exact boundary)")
copy.set(xlabel="users N", ylabel="minimum stable m_O / N [kg]", title="per copy")
for ax in (total, copy):
    ax.set_xticks(ns)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
fig.suptitle("K_T = 2000 N/m, T_d = 1 ms (configs/scaling.yaml)", fontsize=9)
fig.savefig(OUT / "boundary_vs_n.png")

# %%
numbers = {"table1": table_i, "boundary_vs_n": {"n": ns, **frame}, "version": hc.__version__}
(OUT / "api_example.json").write_text(json.dumps(numbers, indent=2) + "\n")
print(f"written to {OUT}/")
