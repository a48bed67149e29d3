# How rare is a fall? The momentum-wheel scooter leaning into turns (momentum_wheel.yaml)
# with a 9 N m wheel motor, below the 10 N m the sizing sweep recommends.
#
# 400 plain Monte Carlo runs see no fall at 9 N m (nor at 10 N m): with 0 falls in 400
# runs the 95 % Wilson interval still reaches 0.95 %. Subset simulation (Au and Beck 2001)
# estimates the probability itself: 2,000 runs per level, each level a tenth as likely as
# the one before, ranked by max |theta| over the run until a level reaches the 30 deg deck
# strike. It finds P(fall) = 2.2e-5 (95 % interval 1.1e-5 to 4.2e-5) in 9,201 runs. With
# torque_max: 10.0 it ends below 1e-9 after 10 levels: the worst inputs (24 kg, COM at
# 0.45 m) peak at 25.77 deg and nothing in the sampled ranges falls (see the README).
# Units: SI, angles in degrees, wheel speeds in rpm. Reference: `escooter schema`.
title: Momentum wheel at 9 N m, how rare is a fall (subset simulation)
description: >
  FL-PD leaning into turns on the paper's path and speed with a momentum wheel
  (0.04 kg m^2, 6,000 rpm, 9 N m); 0-10 kg payload, COM height and start angle sampled;
  plain Monte Carlo and the probability of a fall by subset simulation.
duration: 30.0
time_step: 0.001
initial: {roll_deg: 5.0}
inputs:
  path: {type: lemniscate, a: 15.0}
  speed: {type: sinusoid}
analysis:
  fall_angle_deg: 30.0      # deck strike
plausibility:
  ground_strike_deg: 30.0
controllers:
  - name: LEAN
    law: pd_fl
    kp: 300.0
    kd: 80.0
    reference: lean
    reference_bandwidth_hz: 4.0
    estimates: {mass: 16.0, com_height: 0.36}
    actuator: {type: momentum_wheel, inertia: 0.04, torque_max: 9.0, speed_max_rpm: 6000.0}
uncertainty:
  runs: 400
  seed: 11
  plan: latin_hypercube
  replicates: 10
  reservoir: 50
  parameters:
    scooter.mass: {distribution: uniform, low: 14.0, high: 24.0}            # 0-10 kg payload
    scooter.com_height: {distribution: uniform, low: 0.30, high: 0.45}      # m
    initial.roll_deg: {distribution: uniform, low: -5.0, high: 5.0}
  rare_events:
    runs_per_level: 2000
    events:
      - {metric: fall}
