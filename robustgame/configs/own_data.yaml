# Your own series: a template for the "arrays" dataset (docs/howto/own_data.rst).
#
#   robustgame run own_data --out runs/mine dataset.path=load.csv dataset.columns=[load]
#
# The CSV has a header row and one row per time step (oldest first). Each series is cut, in time
# order, into train / extra / test segments (fractions), then into windows of history_len +
# horizon rows; x0, the controller's initial state, is the last observed value. Every key can be
# overridden on the command line; `robustgame config own_data` prints them all with their defaults.
name: own_data
seed: 0
device: cpu
dtype: float32

dataset:
  name: arrays
  path: series.csv       # a .csv (columns) or .npz (history/future/x0 windows) file
  columns: null          # history channels (null: every column but group_column)
  future_columns: null   # the tracked channels (null: the history's); with one column, q = n = 1
  group_column: null     # a column naming separate series (windows never cross two)
  history_len: 24
  horizon: 12
  stride: 1
  fractions: [0.4, 0.4, 0.2]   # train, extra (as many fresh windows for Data Added), test
  ood_path: null         # a second file whose windows form the OoD test set (then add ood below)

forecaster:
  name: mlp
  hidden_size: 64
  num_layers: 2

adversary:
  name: mlp
  hidden_size: 64
  num_layers: 2
  bound: 0.1             # |delta| < 0.1 std of the training histories (as arima_quick's 0.05: our addition)

controller:
  # one tracked channel: the state follows the forecast, x_{t+1} = x_t - u_t, cost
  # sum_t (x_t - r_t)^2 + u_t^2, from x0 = the last observed value. For q channels give q x q
  # matrices (A = I, B = -I, Q = R = I) and bounds in the data's units.
  name: mpc_native
  A: [[1.0]]
  B: [[-1.0]]
  Q: [[1.0]]
  R: [[1.0]]

solver:
  name: alternating_adam
  lr_min: 1.0e-3
  lr_max: 1.0e-3

game:
  lambda_f: 2.0
  lambda_a: 2.0
  iterations: 300
  batch_size: null
  scale_by_std: true

pretrain:
  epochs: 200
  lr: 1.0e-3
  batch_size: 256

finetune:
  epochs: 50
  lr: 1.0e-3
  batch_size: 256

schemes:
  run: [original, data_added, random, robust]
  n_added: null

random:                  # the Random scheme's noise (its training is finetune's)
  noise_std: 1.0

evaluation:
  conditions: [original, adversarial]   # add ood with dataset.ood_path
  n_trajectories: 3

equilibrium:
  enabled: true
  n_samples: 256

checkpoint:
  every_s: 60
