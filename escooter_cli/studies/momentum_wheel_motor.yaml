# The leaning scooter of momentum_wheel.yaml with a real motor on its wheel: the sizing study.
#
# A DC or BLDC motor at its voltage limit delivers T_stall (1 - |w| / w_noload) while it
# drives the wheel and up to its stall torque while it brakes it (docs: README, "Sizing an
# actuator"). The motor below, 20 N m at standstill and 3,000 rpm without load, spins the
# same 0.04 kg m^2 steel disc (bearings: 6,000 rpm). `scale` multiplies its torques: a
# motor of the same family, larger or smaller, which is what a sizing sweep varies,
#   escooter sweep param studies/momentum_wheel_motor.yaml --runs 400 --max-fall-probability 0.01 \
#     --key controllers.LEAN.actuator.motor.scale --values 0.1:1.0:10
# The drive's efficiency (motor and electronics, 85 %) turns the mechanical energy into the
# battery's: energy_drawn_Wh_per_km and energy_Wh_per_km (with regeneration) in mc_summary.csv.
# Units: SI, angles in degrees, wheel speeds in rpm. Reference: `escooter schema`.
title: Momentum wheel with a motor, leaning into turns
description: >
  FL-PD leaning into turns on the paper's path and speed with a momentum wheel (0.04 kg m^2,
  6,000 rpm) driven by a 20 N m, 3,000 rpm motor at 85 % efficiency; Monte Carlo over a 0-10 kg
  payload and the controller's estimates.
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
    actuator:
      type: momentum_wheel
      inertia: 0.04
      speed_max_rpm: 6000.0
      efficiency: 0.85
      motor: {stall_torque: 20.0, no_load_speed_rpm: 3000.0}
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
