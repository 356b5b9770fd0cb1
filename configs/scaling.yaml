# Scaling experiments (issue 5): the paper's parameters (Section III) with the user pattern
# generalised to N. `orchestrator scale` replaces `users.count` by every N of --n and runs
# both schemes; `orchestrator sweep` varies network.delay_ms. Keys: configs/README.md.
name: scaling
scheme: averaged            # S_2N; `scale`/`sweep` run both schemes regardless
clock: lockstep             # the confirming runs of `scale --distributed` are lockstep; its capacity run is realtime
duration_s: 2.0             # length of every distributed run [s] (lockstep confirms and the realtime capacity run)
rate_hz: 1000               # 1/T
svo:
  mass_kg: 0.15             # m_O (total; each copy m_O/N)
  damping: 5.0              # b_O [Ns/m]
coordination:
  stiffness: 2000.0         # K_T [N/m]
  damping: 30.0             # B_T [Ns/m]
device:
  mass_kg: 0.5              # m_HD
  damping: 5.0              # b_HD [Ns/m]
coupling:
  stiffness: 2000.0         # K_VC [N/m]
  damping: 3.0              # B_VC [Ns/m]
network:
  delay_ms: 1.0             # T_d, one step at 1 kHz
  jitter_ms: 0.0
  loss: 0.0                 # percent
  seed: 1
users:                      # N = 3 gives the paper's 5, -10, 5 N and -0.15, 0.15, -0.15 m
  count: 3
  force_n: 5.0              # F [N]: +F at even indices, the opposite push shared at odd ones
  x0_m: 0.15                # X [m]: even indices start at -X, odd at +X
