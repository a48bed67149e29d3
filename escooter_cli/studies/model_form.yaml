# The model-form gap: the paper's four controllers on a multibody e-scooter.
#
# The same scooter, the same path, the same controllers as studies/paper.yaml; only the
# plant differs. This file is the multibody (Whipple-Carvallo) member of a three-plant
# comparison; studies/model_form_karnopp.yaml is the Karnopp member and studies/paper.yaml
# the one-body member. The three files are identical but for `plant:`, title and
# description (the test suite checks it): the planner's path, speed profile and handlebar
# schedule delta(t) = atan(w^ kappa(s)) are held equal, so any difference in roll and
# torque is the plant's. (The multibody scooter traces a slightly different ground path
# from the same handlebar angle: with the steer axis fixed in the leaning frame,
# tan(delta_ground) = tan(delta) / cos(theta), and trail and tilt add their own.)
#   escooter simulate studies/paper.yaml --out out/mf_paper
#   escooter simulate studies/model_form_karnopp.yaml --out out/mf_karnopp
#   escooter simulate studies/model_form.yaml --out out/mf_whipple
#   escooter report out/mf_paper out/mf_karnopp out/mf_whipple --out out/model_form.html
#   escooter stability studies/model_form.yaml      # the free-steer eigenvalues of this scooter
#
# THE E-SCOOTER PARAMETER SET (Segway ES4 class). No measured multibody set of an e-scooter
# is published that we know of. The set below reproduces the paper's Table I exactly as a
# whole (the test suite checks it): mass 14 kg, centre of mass 0.34 m high and 0.63 m ahead
# of the rear contact, wheelbase 0.84 m, and I_theta = 0.54 kg m^2, the roll moment of
# inertia about the centre of mass (the paper's kinetic energy has (1/2) I_theta theta'^2
# beside (1/2) m V_c^2, so its M = I_theta + m h^2 = 2.1584 kg m^2 is the roll inertia about
# the contact line; docs/model.md section 3). The wheels, the steer geometry and the front
# assembly are estimates, each labelled below with its reasoning and the measurement that
# would settle it; the rear frame is what remains of Table I once they are placed.
#
# What Table I implies. Its h and I_theta allow a mass-weighted spread of height of at
# most sqrt(I_theta / m) = 0.196 m (less, by the bodies' own widths). An ES4 carries about
# half its mass in the deck, 0.1 m above the ground, and its handlebar 1 m up: that needs a
# roll inertia of roughly 1 kg m^2 about the centre of mass, not 0.54. To meet Table I the
# set has a light front assembly (1.4 kg: no stem battery) and a rear frame whose centre of
# mass sits 0.40 m up and 0.645 m forward, higher and further forward than a deck's. Before
# trusting any absolute number of this study, measure I_theta (a pendulum test: hang the
# scooter by two points on the contact line, or swing it about the ground line with a known
# spring, and time the period) and h (tilt the scooter on a scale until the load under it
# vanishes, or weigh one axle with the other lifted by a known height), and the front/rear
# axle loads (two scales: r = w N_front / (m g); Table I's r = 0.63 m puts 75 % of the
# weight on the front wheel).
#
# Units: SI; angles in degrees. Axes of the plant's positions and inertias: x forward,
# y right, z down from the rear contact point (a centre of mass above the ground has a
# negative com_z), upright with the steer straight. Reference: `escooter schema`.
title: Model-form gap, multibody e-scooter (Whipple)
description: >
  The paper's lemniscate, speed profile and four controllers (designed with the one-body
  model's estimates, Table I) on a Whipple-Carvallo e-scooter that reproduces Table I's
  mass, centre of mass and roll inertia; trail, steer tilt, front assembly and wheel
  inertia estimated for a Segway ES4-class scooter.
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
