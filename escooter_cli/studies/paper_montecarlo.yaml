# The paper's uncertain case (Table I, subscript u) widened into distributions.
#
# The paper asks one question: does FL-PD with wrong estimates (m^ = 11.2 kg, h^ = 0.27 m,
# r^ = 0.50 m, measured speed 0.8 v) stay within its bounds? Here the truth varies too:
# a payload of 0 to 10 kg on the deck raises the mass and the centre of mass, the COM may
# sit further forward or back, and the controller's speed sensor and estimates scatter
# around the paper's values. PD is shown alongside (it uses no estimates, so only the
# truth matters to it). No sensor noise: see noisy_roll.yaml for that.
# Units: SI, angles in degrees. Reference: `escooter schema`.
title: Paper's uncertainty case as distributions (payload, sensor quality)
description: >
  Lemniscate and sinusoidal speed as in the paper; true mass, COM height and position
  sampled for a 0-10 kg payload; FL-PD estimates and speed-sensor scale scattered around
  the paper's uncertain values. Latin hypercube in 10 replicates.
duration: 30.0
time_step: 0.001
scooter: {mass: 14.0, com_height: 0.34, com_distance: 0.63, roll_inertia: 0.54, wheelbase: 0.84}
initial: {roll_deg: 10.0}
inputs:
  path: {type: lemniscate, a: 15.0}
  speed: {type: sinusoid, mean: 2.5, amplitude: 2.5, angular_frequency_rad_s: 0.5, phase_deg: 270.0}
controllers:
  - {name: PD, law: pd, kp: 300.0, kd: 80.0}
  - name: PDFLU
    law: pd_fl
    kp: 300.0
    kd: 80.0
    estimates: {mass: 11.2, com_height: 0.27, com_distance: 0.50}
    measurement: {speed_scale: 0.8}
uncertainty:
  runs: 10000
  seed: 2024
  plan: latin_hypercube
  replicates: 10
  estimates: fixed            # the controller keeps its (wrong) beliefs while the truth varies
  reservoir: 100
  parameters:
    # the truth: a 0-10 kg payload on the deck
    scooter.mass: {distribution: uniform, low: 14.0, high: 24.0}                  # kg
    scooter.com_height: {distribution: uniform, low: 0.30, high: 0.45}            # m
    scooter.com_distance: {distribution: uniform, low: 0.50, high: 0.70}          # m
    scooter.roll_inertia: {distribution: lognormal, median: 1.0, sigma: 0.15, relative: true}
    # the controller's beliefs and its speed sensor, around the paper's uncertain values
    controllers.PDFLU.estimates.mass: {distribution: truncated_normal, mean: 11.2, std: 1.0, low: 9.0, high: 14.0}
    controllers.PDFLU.estimates.com_height: {distribution: truncated_normal, mean: 0.27, std: 0.02, low: 0.22, high: 0.34}
    controllers.PDFLU.estimates.com_distance: {distribution: uniform, low: 0.45, high: 0.60}
    controllers.PDFLU.measurement.speed_scale: {distribution: truncated_normal, mean: 0.8, std: 0.05, low: 0.65, high: 1.0}
    # the start: any lean within +-10 deg
    initial.roll_deg: {distribution: uniform, low: -10.0, high: 10.0}
