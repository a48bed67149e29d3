# Roll sensing noise: where PD and "PDU" part ways.
#
# PD uses only the roll angle and rate, so in the paper PD and PDU coincide. A real IMU
# has a bias and white noise, and a real controller runs at a fixed rate. Here PDU
# reads the roll through an IMU-like sensor (0.2 deg bias, 0.3 deg and 2 deg/s noise per
# sample) at 200 Hz; PD is the paper's ideal. FL-PD suffers the same sensor. The bounds
# are then not guarantees (Gaussian noise has no bound; the control is sampled), and the
# tables say so. Units: SI, angles in degrees. Reference: `escooter schema`.
title: Roll sensing noise at 200 Hz
description: >
  The paper's path and speed; PD ideal against PD and FL-PD with a noisy, biased roll
  sensor sampled at 200 Hz; Monte Carlo over the noise and the sensor bias.
duration: 30.0
time_step: 0.001
inputs:
  path: {type: lemniscate, a: 15.0}
  speed: {type: sinusoid}
controllers:
  - {name: PD, law: pd, kp: 300.0, kd: 80.0}
  - name: PDU
    law: pd
    kp: 300.0
    kd: 80.0
    control_rate_hz: 200.0
    measurement: {roll_bias_deg: 0.2, roll_noise_std_deg: 0.3, roll_rate_noise_std_deg_s: 2.0}
  - name: PDFLU
    law: pd_fl
    kp: 300.0
    kd: 80.0
    control_rate_hz: 200.0
    estimates: {mass: 11.2, com_height: 0.27, com_distance: 0.50}
    measurement: {speed_scale: 0.8, roll_bias_deg: 0.2, roll_noise_std_deg: 0.3, roll_rate_noise_std_deg_s: 2.0}
uncertainty:
  runs: 1000
  seed: 7
  plan: random
  reservoir: 100
  parameters:
    # the bias differs from sensor to sensor (calibration error): each controller its own
    controllers.PDU.measurement.roll_bias_deg: {distribution: normal, mean: 0.2, std: 0.2}
    controllers.PDFLU.measurement.roll_bias_deg: {distribution: normal, mean: 0.2, std: 0.2}
