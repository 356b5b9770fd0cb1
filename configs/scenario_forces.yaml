# Forces that change over time and a hand following a target (docs/scenarios.md).
# The paper's three users and parameters (Section III, averaged scheme), but (users 0-based, as users[i]):
#   user 0 pushes 5 N, then 9 N from 1.5 s (a step);
#   user 1 pulls with a sine around -7 N (amplitude 3 N, 1.5 Hz);
#   user 2 is a hand (a spring-damper, K_h = 300 N/m, B_h = 10 N·s/m) whose target moves
#   from -0.15 m to 0 m between 0.5 s and 2.5 s (a ramp), and holds there.
# Every key is described in configs/README.md.
name: scenario_forces
scheme: averaged
clock: realtime
duration_s: 4.0
rate_hz: 1000
svo: {mass_kg: 0.15, damping: 5.0}
coordination: {stiffness: 2000.0, damping: 30.0}
device: {mass_kg: 0.5, damping: 5.0}
coupling: {stiffness: 2000.0, damping: 3.0}
network: {delay_ms: 1.0, seed: 1}
users:
  - x0_m: -0.15
    force: {kind: step, at_s: 1.5, before_n: 5.0, after_n: 9.0}              # F_h [N]
  - x0_m: 0.15
    force: {kind: sine, offset_n: -7.0, amplitude_n: 3.0, frequency_hz: 1.5}   # F_h [N]
  - x0_m: -0.15
    hand:                                                                      # F_h = K_h (x_t - x_HD) - B_h v_HD
      stiffness: 300.0                                                         # K_h [N/m]
      damping: 10.0                                                            # B_h [N·s/m]
      target: {kind: ramp, start_s: 0.5, end_s: 2.5, from_m: -0.15, to_m: 0.0} # x_t [m]
