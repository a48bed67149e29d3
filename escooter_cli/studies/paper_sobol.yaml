# Which uncertainty drives the variance? The paper's uncertain case (paper_montecarlo.yaml)
# with first-order and total Sobol indices instead of rank correlations alone.
#
# sobol_indices requests a Saltelli design: 1024 base samples A and B (the halves of one
# scrambled Sobol sequence) and, for each of the 9 sampled inputs, A with that input taken
# from B: 1024 x (9 + 2) = 11,264 runs. S1 is the share of the variance of an output that
# one input explains alone, ST its share with all its interactions; both per controller
# for max |theta|, max |theta_dot|, peak |tau| and the fall indicator, with bootstrap 95 %
# intervals, in sensitivity.csv beside the rank correlations and in mc_sobol.png.
# Units: SI, angles in degrees. Reference: `escooter schema`.
title: Paper's uncertainty case, Sobol indices (Saltelli design)
description: >
  Lemniscate and sinusoidal speed as in the paper; true mass, COM height and position
  sampled for a 0-10 kg payload; FL-PD estimates and speed-sensor scale scattered around
  the paper's uncertain values. Sobol indices from a Saltelli design of 1024 base samples.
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
  sobol_indices: {base_runs: 1024}    # 1024 x (9 inputs + 2) = 11,264 runs; replaces runs
  seed: 2024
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
