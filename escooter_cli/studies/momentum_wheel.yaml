# A momentum wheel a scooter could carry, upright against leaning into turns.
#
# The paper's torque is unlimited and instantaneous. A real balancing actuator here is a
# flywheel on the deck spun by a motor: the frame receives minus the motor's torque, the
# torque is limited by the motor, and the wheel's speed by its bearings and motor. The
# wheel below is a 4 kg steel disc of 0.28 m diameter (I = m r^2 / 2 = 0.04 kg m^2) at up
# to 6,000 rpm, driven with up to 20 N m: it can store 0.04 x 628 = 25 N m s of angular
# momentum. Holding the scooter upright through a lobe of the paper's lemniscate takes of
# the order of 100 N m s, so the upright controller saturates the wheel and falls; leaning
# into the turns (theta_d from the controller's estimates, docs/model.md section 6) leaves the wheel
# almost idle.
#
# The deck touches the ground long before 90 deg: the fall angle is set to 30 deg. Lean
# angles of 25 deg on the lobes are what a rider would take at 5 m/s on a 5 m radius.
# Units: SI, angles in degrees, wheel speeds in rpm. Reference: `escooter schema`.
#
# Sizing (see the README): sweep one limit with the other generous and ask for P(fall) <= 1 %,
#   escooter sweep param studies/momentum_wheel.yaml --runs 400 --max-fall-probability 0.01 \
#     --key controllers.LEAN.actuator.torque_max --values 2:20:10
#   (and controllers.LEAN.actuator.speed_max_rpm --values log:300:6000:9; the same for UPRIGHT).
# With 400 runs: leaning needs 10 N m and a 1,951 rpm limit (the wheel peaks at 1,400 rpm);
# upright needs 60 N m and a 56,700 rpm limit (peaks 53 N m, 48,000 rpm: 200 N m s).
title: Momentum wheel, upright against leaning into turns
description: >
  FL-PD on the paper's path and speed with a momentum wheel (0.04 kg m^2, 6,000 rpm,
  20 N m); the upright reference of the paper against a lean-into-turns reference;
  Monte Carlo over a 0-10 kg payload and the controller's estimates.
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
  - name: UPRIGHT           # the paper's reference, theta_d = 0
    law: pd_fl
    kp: 300.0
    kd: 80.0
    estimates: {mass: 16.0, com_height: 0.36}
    actuator: {type: momentum_wheel, inertia: 0.04, torque_max: 20.0, speed_max_rpm: 6000.0}
  - name: LEAN              # leaning into turns
    law: pd_fl
    kp: 300.0
    kd: 80.0
    reference: lean
    reference_bandwidth_hz: 4.0
    estimates: {mass: 16.0, com_height: 0.36}
    actuator: {type: momentum_wheel, inertia: 0.04, torque_max: 20.0, speed_max_rpm: 6000.0}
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
