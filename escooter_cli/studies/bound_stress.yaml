# Where the paper's bounds fail and the worst-case bounds hold.
#
# FL-PD knows mass, COM height and speed exactly (so G~ = 0 and the centrifugal terms
# cancel) but believes the COM sits over the rear contact point (r^ = 0). What is left
# is C~ = m h r psi_ddot: with a triangle-wave steering command, delta_dot is a square
# wave, and so is the disturbance. Timed at the loop's damped period it switches sign
# exactly when the impulse response does: the worst case of docs/model.md, section 5.2
# (a disturbance that switches sign at the right times exceeds Lemma 1's bound; for
# zeta < 0.268 it exceeds Theorem 1's as well).
#
#   LIGHT: K_d = 8 N m s/rad, zeta = 0.157. Lemma 1 and Theorem 1 are exceeded; the L1
#          and tight bounds (worst case for |d| <= U~) hold.
#   PAPER: the paper's K_d = 80 on the same road: every bound holds.
#
# The triangle period 0.5397 s = 2 pi / omega_d for M = 2.1584 kg m^2, K_p = 300 N m/rad,
# K_d = 8 N m s/rad. Units: SI, angles in degrees. Reference: `escooter schema`.
title: Bound stress test (square-wave disturbance at resonance)
description: >
  Constant 3 m/s, triangle-wave steering of 1 deg at the lightly damped loop's damped
  period; FL-PD with a wrong COM distance, at light and at the paper's damping.
duration: 20.0
time_step: 0.0005
initial: {roll_deg: 0.0, roll_rate_deg_s: 0.0}
inputs:
  steering: {type: triangle, amplitude_deg: 1.0, period: 0.5397}
  speed: {type: constant, speed: 3.0}
analysis:
  settle_time: auto
  output_interval: 0.005
controllers:
  - name: LIGHT
    law: pd_fl
    kp: 300.0
    kd: 8.0
    estimates: {com_distance: 0.0}
  - name: PAPER
    law: pd_fl
    kp: 300.0
    kd: 80.0
    estimates: {com_distance: 0.0}
