# Momentum-wheel sizing on the multibody e-scooter (the model-form gap, hardware): the
# study of studies/momentum_wheel.yaml (see its header for the wheel and the sizing
# commands) with the whipple plant of studies/model_form.yaml as the truth. The controllers
# keep their one-body estimates. Sizing, as for the one-body study:
#   escooter sweep param studies/model_form_momentum_wheel.yaml --runs 200 --max-fall-probability 0.01 \
#     --controller LEAN --key controllers.LEAN.actuator.torque_max --values 2:20:10
#   (and controllers.LEAN.actuator.speed_max_rpm --values log:300:6000:9; the same for UPRIGHT).
# Measured (README, "Sizing the momentum wheel on the multibody e-scooter"): leaning needs
# 10 N m, as on the one-body plant, and a 2,837 rpm speed limit against the one-body 1,800
# rpm (both demonstrated with 400 runs): the wheel peaks at 2,090 rpm (q95) against 1,360.
# The wheel is the one-body study's (0.04 kg m^2, 20 N m, 6,000 rpm), its axle on the rear
# frame's roll axis and its mass within the rear frame's; at its speed limit the motor
# torque follows the whipple roll equation's own inertia and torques (docs/model.md, the
# momentum wheel on the multibody plant).
# Units: SI, angles in degrees, wheel speeds in rpm. Reference: `escooter schema`.
title: Momentum wheel on the multibody e-scooter
description: >
  The momentum-wheel study (momentum_wheel.yaml) on the multibody e-scooter of
  model_form.yaml: FL-PD with the upright and the lean-into-turns reference, a 0-10 kg
  payload on the deck; the smallest torque and wheel speed limits for P(fall) <= 1 %.
duration: 30.0
time_step: 0.001
plant:
  type: whipple
  wheelbase: 0.84              # m, Table I
  # Trail: with the front axle on the steer axis (no fork offset, as on most kick-scooter
  # forks seen in side view), c = r_F tan(lambda) = 0.108 tan(15 deg) = 0.029 m. Uncertain
  # by about +-0.015 m (a 10 mm fork offset either way). Settle it with a plumb line from the
  # axle and a straight edge along the stem to the floor: the distance between the two
  # marks on the floor, measured with calipers or a steel rule, is the trail.
  trail: 0.029                 # m, estimated
  # Steer-axis tilt: the stem of an ES4 leans back about 15 deg from the vertical in side
  # photographs (head angle about 75 deg); +-3 deg. Settle it with an inclinometer (a phone
  # will do) on the stem, the scooter upright on level ground.
  steer_axis_tilt_deg: 15.0    # deg, estimated
  rear_wheel:                  # R: 8.5 in solid tyre, rim and brake drum
    radius: 0.108              # m, half of 8.5 in (0.216 m); settle: tape round the tyre / (2 pi)
    # 1.2 kg: a 0.5 kg tyre, 0.4 kg rim, 0.3 kg brake and bearings (weigh the wheel on a scale).
    mass: 1.2                  # kg, estimated
    # spin: tyre as an annulus 0.075-0.108 m (0.5 kg: 0.0043) plus rim and hub as a 0.075 m
    # disc (0.7 kg: 0.0020), rounded up to 0.007; about a diameter a thin wheel has half the
    # spin moment plus m w^2 / 12 for its 0.05 m width, 0.0038. Settle both with a
    # pendulum test: swing the wheel on a knife edge through its rim (spin moment) and
    # hanging by its tyre's side (diameter moment), then subtract m d^2.
    inertia_xx: 0.0038         # kg m^2, estimated
    inertia_yy: 0.0070         # kg m^2, estimated
  rear_frame:                  # B: deck, battery, controller, rear fender, head tube
    # What remains of Table I: mass 14 - 1.2 - 2.4 - 1.4 kg; its centre of mass and roll
    # moment make the whole scooter's 0.63 m, 0.34 m and 0.54 kg m^2 exactly (see above).
    # I_yy, I_zz: a box 0.55 m long, 0.16 m wide, 0.20 m high (m (a^2 + b^2) / 12); I_xz 0
    # by fore-aft symmetry (estimated). Settle them with a trifilar pendulum of the folded
    # frame, or from the whole scooter's pendulum tests less the other bodies.
    mass: 9.0                  # kg, from Table I
    com_x: 0.6449333           # m, from Table I
    com_z: -0.3957778          # m, from Table I (0.396 m above the ground)
    inertia: {xx: 0.0379316, yy: 0.257, zz: 0.246, xz: 0.0}   # kg m^2 (xx from Table I; yy, zz estimated)
  front_assembly:              # H: fork, stem, handlebar (steered)
    # 1.4 kg on the steer axis: stem tube 0.5 kg from 0.20 to 0.95 m up (a slender rod),
    # handlebar with grips, throttle and brake lever 0.45 kg at 1.00 m (a rod 0.43 m wide),
    # fork and mudguard 0.45 kg at 0.16 m; lighter than an ES4's (no stem battery), which
    # Table I's roll inertia requires (see above). Centre of mass on the steer axis, 0.578 m
    # up; the tensor from the three parts (the rod along the tilted axis gives I_xz < 0).
    # Settle it: weigh the removed stem and fork, balance it on a knife edge for the centre
    # of mass, swing it as a pendulum about two axes for the inertia.
    mass: 1.4                  # kg, estimated
    com_x: 0.714               # m, estimated
    com_z: -0.578              # m, estimated
    inertia: {xx: 0.1907, yy: 0.1972, zz: 0.0204, xz: -0.0488}   # kg m^2, estimated
  front_wheel:                 # F: 8.5 in tyre on a 300 W hub motor
    radius: 0.108              # m, as the rear
    # 2.4 kg: hub motor (rotor shell and magnets 1.0 kg, stator and axle 0.9 kg) and tyre
    # 0.5 kg (weigh it). The stator turns with the fork, not with the wheel: only rotor and
    # tyre spin, 0.0043 (tyre) + 0.0055 (rotor shell, a ring 0.06-0.075 m), about 0.010;
    # about a diameter the whole wheel, 0.0065. Settle them with the pendulum tests of the
    # rear wheel (the spin moment with the motor's phases open, so that it turns freely).
    mass: 2.4                  # kg, estimated
    inertia_xx: 0.0065         # kg m^2, estimated
    inertia_yy: 0.0100         # kg m^2, estimated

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
    # a 0-10 kg payload rides in the rear frame: with it 9-19 kg, its centre of mass 0.30-0.50 m up (the
    # one-body study samples the whole scooter's mass 14-24 kg and COM height 0.30-0.45 m)
    plant.rear_frame.mass: {distribution: uniform, low: 9.0, high: 19.0}         # kg
    plant.rear_frame.com_z: {distribution: uniform, low: -0.50, high: -0.30}     # m
    initial.roll_deg: {distribution: uniform, low: -5.0, high: 5.0}
