# The simulation of Lin, Jafari and Liu, "Dynamic Modeling and Stability Analysis of
# Balancing in Riderless Electric Scooters" (arXiv 2407.09078): a Segway ES4 (Table I)
# drives a lemniscate of Bernoulli (a = 15 m) with v = 2.5 + 2.5 sin(t/2 + 3 pi/2) m/s,
# balanced by an external torque. Four controllers as in the paper's Fig. 3.
# Units: SI, angles in degrees (keys ending _deg). Reference: `escooter schema`.
title: Paper reproduction (Lin, Jafari, Liu 2024)
description: >
  Lemniscate path with the sinusoidal speed profile, Table I parameters, PD and
  feedback-linearized PD with and without the paper's parameter and speed errors.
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
