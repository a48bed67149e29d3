# Harsh braking during a lane change. The scooter cruises at 5 m/s, starts a 3.5 m
# minimum-jerk lane change after 10 m, and brakes at t = 3 s with a peak deceleration of
# 0.95 m/s^2 (Dozza et al. measured harsh e-scooter braking at 0.7 +- 0.25 m/s^2) until
# it stops, so steering and deceleration overlap: both terms of C (r psi_ddot and
# psi_dot v) act at once. Units: SI, angles in degrees. Reference: `escooter schema`.
title: Lane change while braking hard
description: >
  Straight at 5 m/s, 3.5 m lane change over 25 m starting at 10 m, braking from
  t = 3 s at up to 0.95 m/s^2 to a stop; PD and FL-PD with perfect and uncertain estimates.
duration: 15.0
time_step: 0.001
initial: {roll_deg: 0.0, roll_rate_deg_s: 0.0}
inputs:
  path:
    type: lane_change
    start: 10.0             # m of straight road before the manoeuvre
    length: 25.0            # m, longitudinal length of the shift
    offset: 3.5             # m to the left (one lane)
  speed:
    type: trapezoid
    start_speed: 5.0        # m/s, already cruising
    cruise_speed: 5.0
    acceleration: 1.0
    deceleration: 0.95      # m/s^2, harsh braking
    brake_time: 3.0         # s
    final_speed: 0.0
analysis:
  settle_time: 0.0          # start at rest upright: the whole run counts
controllers:
  - {name: PD, law: pd, kp: 300.0, kd: 80.0}
  - {name: PDFL, law: pd_fl, kp: 300.0, kd: 80.0}
  - name: PDFLU
    law: pd_fl
    kp: 300.0
    kd: 80.0
    estimates: {mass: 11.2, com_height: 0.27, com_distance: 0.50}
    measurement: {speed_scale: 0.8, steering_bias_deg: 0.5}
