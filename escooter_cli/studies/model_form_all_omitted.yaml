# The model-form gap, one omission at a time: every omission of the one-body model applied.
# Generated from studies/model_form.yaml by escooter_cli.modelform.omission_scenarios (the same
# scooter to the one-body model; path, speeds and controllers unchanged). Regenerate all of
# them with `python -m tests.test_modelform` after changing model_form.yaml.
#   escooter simulate studies/model_form_all_omitted.yaml --out out/mf_all_omitted
# Units: SI; angles in degrees; plant axes x forward, z down. Reference: `escooter schema`.
title: 'Model-form gap, multibody e-scooter (Whipple): all omitted'
description: 'One-at-a-time table of the model-form gap: every omission of the one-body model applied.
  The plant of Model-form gap, multibody e-scooter (Whipple) with the same total mass, centre of mass
  and roll inertia; path, speeds and controllers unchanged.'
duration: 30.0
time_step: 0.001
gravity: 9.81
model: corrected
scooter:
  mass: 14.0
  com_height: 0.34
  com_distance: 0.63
  roll_inertia: 0.54
  wheelbase: 0.84
plant:
  type: whipple
  wheelbase: 0.84
  trail: 0.0
  steer_axis_tilt_deg: 0.0
  rear_wheel:
    radius: 0.108
    mass: 0.0
    inertia_xx: 0.0
    inertia_yy: 0.0
  rear_frame:
    mass: 14.0
    com_x: 0.6299999785714286
    com_z: -0.34000001428571425
    inertia:
      xx: 0.5400000667555571
      yy: 1.1184896644177822
      zz: 1.1184896644177822
      xz: 0.0
  front_assembly:
    mass: 0.0
    com_x: 0.0
    com_z: 0.0
    inertia:
      xx: 0.0
      yy: 0.0
      zz: 0.0
      xz: 0.0
  front_wheel:
    radius: 0.108
    mass: 0.0
    inertia_xx: 0.0
    inertia_yy: 0.0
initial:
  roll_deg: 10.0
  roll_rate_deg_s: 0.0
inputs:
  path:
    type: lemniscate
    a: 15.0
    heading_deg: 0.0
  speed:
    type: sinusoid
    mean: 2.5
    amplitude: 2.5
    angular_frequency_rad_s: 0.5
    phase_deg: 270.0
analysis:
  settle_time: auto
  fall_angle_deg: 90.0
  output_interval: 0.01
controllers:
- name: PD
  law: pd
  kp: 300.0
  kd: 80.0
- name: PDU
  law: pd
  kp: 300.0
  kd: 80.0
  estimates:
    mass: 11.2
    com_height: 0.27
    com_distance: 0.5
  measurement:
    speed_scale: 0.8
- name: PDFL
  law: pd_fl
  kp: 300.0
  kd: 80.0
- name: PDFLU
  law: pd_fl
  kp: 300.0
  kd: 80.0
  estimates:
    mass: 11.2
    com_height: 0.27
    com_distance: 0.5
  measurement:
    speed_scale: 0.8
