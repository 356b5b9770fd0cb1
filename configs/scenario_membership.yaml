# Users who join late and leave early (docs/scenarios.md).
# The paper's three users (Section III, averaged scheme; forces 6, -10, 4 N, balanced), and
# (users 0-based, as users[i]):
#   user 3 joins at 1.0 s pushing 6 N: its copy starts from the mean of the others' states
#     it holds; every copy becomes m_O/4, and the forces no longer balance (+6 N): all drift;
#   user 0 leaves at 2.5 s: the three left are m_O/3 each, their forces balance again.
# Every key is described in configs/README.md.
name: scenario_membership
scheme: averaged
clock: realtime
duration_s: 4.0
rate_hz: 1000
svo: {mass_kg: 0.15, damping: 5.0}
coordination: {stiffness: 2000.0, damping: 30.0}
device: {mass_kg: 0.5, damping: 5.0}
coupling: {stiffness: 2000.0, damping: 3.0}
network: {delay_ms: 1.0, seed: 1}
users:                                        # F_h [N], x_HD(0) [m], t_join / t_leave [s]
  - {force_n: 6.0, x0_m: -0.15, leave_s: 2.5}
  - {force_n: -10.0, x0_m: 0.15}
  - {force_n: 4.0, x0_m: -0.10}
  - {force_n: 6.0, x0_m: 0.0, join_s: 1.0}
