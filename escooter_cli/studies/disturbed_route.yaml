# The paper's route with what a real route adds (docs/model.md, section 5.7): the
# lemniscate of studies/paper.yaml on a road cambered 2 degrees, a curb struck at 8 s
# (a roll impulse of 2 N m s over 50 ms) and a crosswind gust of 40 N peak at 0.6 m
# from 12 s to 14 s. The same four controllers; every bound includes the disturbances.
# Units: SI, angles in degrees (keys ending _deg). Reference: `escooter schema`.
title: The paper's route with camber, a curb and a gust
description: >
  Lemniscate path with the sinusoidal speed profile and Table I parameters, on a 2 degree
  cross-slope, with a curb's roll impulse at 8 s and a (1 - cos) crosswind gust at 12 s.
duration: 30.0          # s
time_step: 0.001        # s, fixed-step RK4
gravity: 9.81           # m/s^2
model: corrected        # or paper-as-printed (the sign of the h psi_dot sin(theta) term)

scooter:                # the true scooter, Table I (subscript a)
  mass: 14.0            # kg
  com_height: 0.34      # m, h
  com_distance: 0.63    # m, r
  roll_inertia: 0.54    # kg m^2, I_theta
  wheelbase: 0.84       # m, w_b

initial:
  roll_deg: 10.0        # theta(0)
  roll_rate_deg_s: 0.0

disturbances:
  camber_deg: 2.0         # the road falls 2 degrees to the left of the heading
  impulse: 2.0            # N m s: a curb struck at speed, about the contact line
  impulse_time: 8.0       # s, start of the pulse (a whole number of time steps)
  impulse_duration: 0.05  # s, half-sine pulse: peak pi J / (2 T) = 62.8 N m
  gust_force: 40.0        # N, peak lateral force, pushing to the right of the heading
  gust_height: 0.6        # m, its line of action above the road
  gust_start: 12.0        # s
  gust_duration: 2.0      # s, F (1 - cos(2 pi (t - 12) / 2)) / 2

inputs:
  path:
    type: lemniscate
    a: 15.0             # m
    heading_deg: 0.0    # psi(0)
  speed:
    type: sinusoid      # v = mean + amplitude sin(angular_frequency t + phase)
    mean: 2.5           # m/s
    amplitude: 2.5      # m/s
    angular_frequency_rad_s: 0.5
    phase_deg: 270.0    # 3 pi / 2

analysis:
  settle_time: auto     # five time constants of the slowest linearised pole
  fall_angle_deg: 90.0
  output_interval: 0.01 # s between rows of timeseries.csv

controllers:
  - name: PD            # no uncertainty
    law: pd
    kp: 300.0           # N m/rad
    kd: 80.0            # N m s/rad
  - name: PDU           # the paper's uncertain case; PD ignores model estimates
    law: pd
    kp: 300.0
    kd: 80.0
    estimates: {mass: 11.2, com_height: 0.27, com_distance: 0.50}
    measurement: {speed_scale: 0.8}
  - name: PDFL          # feedback-linearized PD with perfect knowledge
    law: pd_fl
    kp: 300.0
    kd: 80.0
  - name: PDFLU         # Table I subscript u: m = 11.2 kg, h = 0.27 m, r = 0.50 m, v_u = 0.8 v_a
    law: pd_fl
    kp: 300.0
    kd: 80.0
    estimates: {mass: 11.2, com_height: 0.27, com_distance: 0.50}
    measurement: {speed_scale: 0.8}
