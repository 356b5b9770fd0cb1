# The paper's three-user experiment, proposed scheme S_23 (coordination to the average of the
# other copies). Parameters from Section III; m_O = 0.15 kg, K_T = 2000 N/m, Td = 1 ms.
# Every key is described in configs/README.md.
name: three_users_avg
scheme: averaged            # S_2N: one coupler per site, to the mean of the other copies
clock: realtime             # 1 kHz on the wall clock; lockstep: virtual time, deterministic
duration_s: 2.0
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
users:                      # F_h [N] and x_HD(0) [m]
  - {force_n: 5.0, x0_m: -0.15}
  - {force_n: -10.0, x0_m: 0.15}
  - {force_n: 5.0, x0_m: -0.15}
