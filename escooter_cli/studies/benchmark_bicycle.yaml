# The benchmark bicycle of Meijaard, Papadopoulos, Ruina and Schwab, "Linearized dynamics
# equations for the balance and steer of a bicycle: a benchmark and review", Proc. R. Soc. A
# 463 (2007), Table 1, as a whipple plant. `escooter stability` gives its free-steer
# eigenvalues against speed and its weave and capsize speeds (the paper: 4.292382 and
# 6.024262 m/s). Axes of positions and inertias as in the paper: x forward, y right, z down
# (so a centre of mass above the ground has a negative com_z); SI units, the steer-axis
# tilt in degrees (pi/10 rad).
# `escooter simulate` rides it straight ahead at 5 m/s with the handlebar held straight (the
# steer prescribed, as for a steer-by-wire scooter): the self-stability of the free-steer
# bicycle at this speed needs the steer free, so the roll torque balances it, and K_p must
# exceed its G = -g K0_11 = 794 N m/rad.
title: Benchmark bicycle (Meijaard et al. 2007)
description: >
  The Whipple-Carvallo bicycle with the benchmark parameters, a rigid rider in the rear
  frame; its linearised equations and eigenvalues are published to fourteen digits.
duration: 10.0
time_step: 0.001
gravity: 9.81
# scooter: omitted, so the paper's Table I: the one-body model that the controllers' estimates
# default to (the plant below is the truth).

plant:
  type: whipple
  wheelbase: 1.02              # m, w
  trail: 0.08                  # m, c
  steer_axis_tilt_deg: 18.0    # lambda = pi/10
  rear_wheel:                  # R
    radius: 0.3                # m
    mass: 2.0                  # kg
    inertia_xx: 0.0603         # kg m^2, about a diameter
    inertia_yy: 0.12           # kg m^2, about the axle
  rear_frame:                  # B, with the rider
    mass: 85.0
    com_x: 0.3                 # m ahead of the rear contact
    com_z: -0.9                # m: 0.9 m above the ground
    inertia: {xx: 9.2, yy: 11.0, zz: 2.8, xz: 2.4}
  front_assembly:              # H, fork and handlebar
    mass: 4.0
    com_x: 0.9
    com_z: -0.7
    inertia: {xx: 0.05892, yy: 0.06, zz: 0.00708, xz: -0.00756}
  front_wheel:                 # F
    radius: 0.35
    mass: 3.0
    inertia_xx: 0.1405
    inertia_yy: 0.28

initial:
  roll_deg: 1.0
  roll_rate_deg_s: 0.0

inputs:
  path: {type: straight, heading_deg: 0.0}
  speed: {type: constant, speed: 5.0}

controllers:
  - name: PD
    law: pd
    kp: 2000.0
    kd: 300.0
