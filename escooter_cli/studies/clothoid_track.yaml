# A road of straights and 90-degree turns of radius 12 m, each eased in and out by
# clothoids (Euler spirals: curvature linear in arc length), the layout of roads and
# tracks. The three turns differ only in their transitions, 1 m, 6 m and 15 m, driven at
# a constant 5 m/s: the curvature builds up in 0.2 s, 1.2 s and 3 s, and the yaw
# acceleration on a clothoid is v^2 / (R T) = 2.08, 0.35 and 0.14 rad/s^2. The steady
# lean on each arc is the same; what the transition changes is how fast it must be
# reached. With PD (slow pole of its loop at 3.5 1/s, time constant 0.29 s) the peak roll
# rate in the three turns is 7.7, 1.9 and 0.75 deg/s and the peak torque 16.6, 12.5 and
# 12.0 N m: a 1 m transition is nearly a curvature step, one of 6 m (1.2 s) already lets
# the lean follow the curvature. FL-PD cancels C with its model and stays upright; with
# 20 % wrong estimates (PDFLU) the rest of C leans it by 1.2 deg on every arc, reached
# with peak roll rates of 4.4, 1.0 and 0.4 deg/s. (The peaks per turn are those of
# timeseries.csv between the start of a turn and the start of the next.)
# Units: SI, angles in degrees. Reference: `escooter schema`.
title: Clothoid track, three transitions
description: >
  Straights and three 90-degree turns of radius 12 m (left, right, left) entered and left
  by clothoids of 1 m, 6 m and 15 m, at a constant 5 m/s; paper gains, perfect and
  uncertain estimates.
duration: 34.0
time_step: 0.001
initial: {roll_deg: 0.0, roll_rate_deg_s: 0.0}
inputs:
  path:
    type: clothoid_track
    segments:
      - {length: 15.0}                                    # m of straight road
      - {radius: 12.0, angle_deg: 90.0, transition: 1.0}  # left, nearly a curvature step
      - {length: 25.0}
      - {radius: 12.0, angle_deg: -90.0, transition: 6.0} # right
      - {length: 25.0}
      - {radius: 12.0, angle_deg: 90.0, transition: 15.0} # left, mostly clothoid (3.8 m of arc)
      - {length: 30.0}
  speed: {type: constant, speed: 5.0}
analysis:
  settle_time: 0.0          # start at rest upright on the straight: the whole run counts
controllers:
  - {name: PD, law: pd, kp: 300.0, kd: 80.0}
  - {name: PDFL, law: pd_fl, kp: 300.0, kd: 80.0}
  - name: PDFLU             # 20 % light on mass and heights, speed read 20 % low
    law: pd_fl
    kp: 300.0
    kd: 80.0
    estimates: {mass: 11.2, com_height: 0.27, com_distance: 0.50}
    measurement: {speed_scale: 0.8}
