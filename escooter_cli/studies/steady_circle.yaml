# A steady left turn: the paper's scooter speeds up smoothly to 4 m/s on a circle of
# 10 m radius and then holds speed, so the centrifugal torque C settles to a constant
# (about m h v^2 / R = 7.6 N m). Upright PD then keeps a small steady lean and a steady
# torque; FL-PD cancels C with its model. Edit radius and cruise_speed to explore:
# lateral acceleration v^2 / R above mu g (0.8 g) is flagged as implausible.
# Units: SI, angles in degrees. Reference: `escooter schema`.
title: Steady circle, R = 10 m at 4 m/s
description: >
  Circle of radius 10 m to the left, speed rising from rest to 4 m/s (peak
  acceleration 1 m/s^2) and then constant; paper gains, perfect and uncertain estimates.
duration: 20.0
time_step: 0.001
scooter: {mass: 14.0, com_height: 0.34, com_distance: 0.63, roll_inertia: 0.54, wheelbase: 0.84}
initial: {roll_deg: 0.0, roll_rate_deg_s: 0.0}
inputs:
  path: {type: circle, radius: 10.0, direction: left}
  speed:
    type: trapezoid
    start_speed: 0.0        # m/s
    cruise_speed: 4.0       # m/s
    acceleration: 1.0       # m/s^2, peak of the smoothed ramp (ramp lasts 7.5 s)
    deceleration: 1.0       # m/s^2 (unused: no brake_time)
analysis:
  settle_time: 10.0         # s: judge the steady turn, after the speed ramp
controllers:
  - {name: PD, law: pd, kp: 300.0, kd: 80.0}
  - {name: PDFL, law: pd_fl, kp: 300.0, kd: 80.0}
  - name: PDFLU             # 20 % light on mass and heights, speed read 20 % low
    law: pd_fl
    kp: 300.0
    kd: 80.0
    estimates: {mass: 11.2, com_height: 0.27, com_distance: 0.50}
    measurement: {speed_scale: 0.8}
