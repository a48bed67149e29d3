# The model-form gap, Karnopp member: the paper's one-body roll equation plus Karnopp's
# yaw-pitch inertia term, for the same e-scooter as studies/model_form.yaml (see its
# header for the comparison and the parameter set). Identical to studies/paper.yaml and
# studies/model_form.yaml but for `plant:`, title and description (the test suite checks
# it): the same path, speed profile, handlebar schedule and controllers.
#   escooter simulate studies/model_form_karnopp.yaml --out out/mf_karnopp
# Units: SI; angles in degrees. Reference: `escooter schema`.
title: Model-form gap, one-body e-scooter with Karnopp's term
description: >
  The paper's lemniscate, speed profile and four controllers on the one-body scooter of
  Table I with Karnopp's yaw-pitch inertia term, its I_yy and I_zz those of the multibody
  e-scooter of model_form.yaml lumped into one body.
duration: 30.0          # s
time_step: 0.001        # s, fixed-step RK4
gravity: 9.81           # m/s^2
model: corrected        # the controllers' one-body model (the sign of the h psi_dot sin(theta) term)

scooter:                # the one-body model of this scooter, Table I (the controllers' estimates default to it)
  mass: 14.0            # kg
  com_height: 0.34      # m, h
  com_distance: 0.63    # m, r
  roll_inertia: 0.54    # kg m^2, I_theta
  wheelbase: 0.84       # m, w_b

plant:
  # Karnopp's one-body roll equation, M theta'' = tau + C cos + G sin + (I_yy - I_zz) psi'^2 sin cos:
  # the central moments of the multibody e-scooter of studies/model_form.yaml lumped into one
  # rigid body, upright and steered straight (escooter_cli.modelform.one_body; the test suite
  # recomputes them). Its roll moment is scooter.roll_inertia, 0.54 kg m^2.
  type: karnopp
  pitch_inertia: 1.366274      # kg m^2, I_yy about the lateral axis through the centre of mass
  yaw_inertia: 0.870705        # kg m^2, I_zz about the vertical axis through the centre of mass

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
  - name: PDFL          # feedback-linearized PD with the one-body model's exact values
    law: pd_fl
    kp: 300.0
    kd: 80.0
  - name: PDFLU         # Table I subscript u: m = 11.2 kg, h = 0.27 m, r = 0.50 m, v_u = 0.8 v_a
    law: pd_fl
    kp: 300.0
    kd: 80.0
    estimates: {mass: 11.2, com_height: 0.27, com_distance: 0.50}
    measurement: {speed_scale: 0.8}
