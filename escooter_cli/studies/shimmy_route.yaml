# The paper's route with a shimmying handlebar (docs/model.md, section 5.7): the lemniscate
# of studies/paper.yaml, its handlebar oscillating 1 degree about the planner's command at
# 6 Hz. The controllers keep the planner's command (they do not measure the shimmy), so its
# centrifugal torque is all disturbance; every bound includes it. The Monte Carlo samples
# the shimmy's amplitude and frequency, and every run draws its own phase.
# Units: SI, angles in degrees (keys ending _deg). Reference: `escooter schema`.
title: The paper's route with handlebar shimmy
description: >
  Lemniscate path with the sinusoidal speed profile and Table I parameters, the handlebar
  shimmying 1 degree at 6 Hz about the planner's steering.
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
  shimmy_amplitude_deg: 1.0   # the handlebar's oscillation about the planner's steering angle
  shimmy_frequency_hz: 6.0    # at least 40 time steps per period
  shimmy_phase_deg: 0.0       # of the nominal run; each Monte Carlo run draws its own (shimmy_random_phase)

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

uncertainty:
  runs: 200
  seed: 21
  plan: latin_hypercube
  replicates: 10
  reservoir: 20
  parameters:
    disturbances.shimmy_amplitude_deg: {distribution: uniform, low: 0.5, high: 2.0}   # deg
    disturbances.shimmy_frequency_hz: {distribution: uniform, low: 4.0, high: 10.0}   # Hz
