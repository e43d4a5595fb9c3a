# Lane-change experiment at the paper's sizes (design §4, paper §IV-C).
#
#   robustgame run configs/lane_change.yaml --out runs/lane_change
#
# Two cars swap lanes on a straight two-lane road (highway-env's IDM/MOBIL drivers with the
# dataset's negotiation rule; the paper's human-driving data is not public). History: both cars'
# [px, py, vx, vy] for H = 20 steps ([N, 20, 8]); future: the ego car's for F = 20 steps
# ([N, 20, 4]); dt = 0.1 s. The adversary perturbs only the other car's four channels (the
# dataset's adversary_channels). Train/test speeds <= 35 m/s, OoD speeds > 35 m/s.
name: lane_change
seed: 0
device: cpu
dtype: float32

dataset:
  name: lane_change
  n_train: 500
  n_test: 100
  n_ood: 100
  n_extra: 500           # fresh training-distribution trials for the Data Added scheme
  behaviour: negotiate
  dt: 0.1
  workers: 1             # simulation processes; the generated splits are cached on disk

forecaster:
  name: mlp
  hidden_size: 128
  num_layers: 2

adversary:
  name: mlp
  hidden_size: 128
  num_layers: 2
  # The threat model (design §6): |delta| <= 0.3 sigma_H per channel, on the other car's four channels
  # (the dataset's adversary_channels). Unbounded, a fresh attacker with lambda_a = 10 drove J to ~1e13:
  # the best response does not exist, so neither does an equilibrium.
  bound: 0.3

controller:
  # The ego car as a double integrator per axis, x = [px, py, vx, vy], u = [ax, ay], dt = 0.1 s,
  # exact zero-order hold (robustgame.controllers.dynamics.double_integrator(0.1, 2)):
  #   p <- p + dt v + dt^2/2 a,   v <- v + dt a.
  # The forecast of the ego's [px, py, vx, vy] is the reference (C = I, E = 0); Q = I4, R = I2.
  name: mpc_native
  A: [[1.0, 0.0, 0.1, 0.0],
      [0.0, 1.0, 0.0, 0.1],
      [0.0, 0.0, 1.0, 0.0],
      [0.0, 0.0, 0.0, 1.0]]
  B: [[0.005, 0.0],
      [0.0, 0.005],
      [0.1, 0.0],
      [0.0, 0.1]]
  Q: [[1.0, 0.0, 0.0, 0.0],
      [0.0, 1.0, 0.0, 0.0],
      [0.0, 0.0, 1.0, 0.0],
      [0.0, 0.0, 0.0, 1.0]]
  R: [[1.0, 0.0],
      [0.0, 1.0]]
  # Actuator and speed limits of a passenger car (our choice; the paper gives no values):
  # longitudinal acceleration in [-6, 3] m/s^2 (hard braking .. brisk acceleration), lateral in
  # [-4, 4] m/s^2 (the data's lane changes peak near 6 m/s^2, so this binds during them);
  # forward speed in [0, 60] m/s (above every OoD speed, so x0 is always inside the box), lateral
  # speed in [-6, 6] m/s (the data's lane changes reach about 4 m/s). No position bounds.
  u_min: [-6.0, -4.0]
  u_max: [3.0, 4.0]
  x_min: [-.inf, -.inf, 0.0, -6.0]
  x_max: [.inf, .inf, 60.0, 6.0]

solver:
  name: alternating_adam
  lr_min: 1.0e-3
  lr_max: 1.0e-3

game:
  lambda_f: 10.0
  lambda_a: 10.0
  iterations: 2000       # the paper reports an LNE after about 2000 iterations
  batch_size: null       # full batch, as in the paper
  tol: null
  scale_by_std: true     # norms of J in units of the training data's per-channel std

pgd:                     # the robust_pgd scheme (design §6): the forecaster against the per-sample inner max
  iterations: 700          # forecaster Adam steps from the pre-trained forecaster
  lr: 1.0e-3
  steps: 7               # K projected sign-gradient ascent steps on J per outer step, random start
  step_size: null        # 2.5 * bound / K (Madry et al.)
  restarts: 1
  batch_size: null       # full batch

attack:                  # the `attack` condition: a fresh per-sample attack on each frozen forecaster
  objective: reported    # maximise the cost the table reports (penalty-free); `penalised`: J_i, then reported
  members: [sign, l2, random_search, transfer]   # every sample keeps the worst case over the ensemble
  steps: 50              # PGD (sign, l2) in the box |delta| <= adversary.bound * sigma_H
  restarts: 2            # per PGD member
  step_size: null
  queries: 100           # the gradient-free random search's evaluations per sample

selection:               # keep the game iterate that is best on validation data (never the test set)
  data: {split: extra, dataset: {seed: 1000, n_extra: 100}}   # a fresh draw of the training distribution
  every: 25
  attack_steps: 10       # validation score = clean cost + cost under a 10-step attack
  patience: 8            # stop after 8 checks (200 steps) without a better score: the kept iterate is the best either way

pretrain:
  epochs: 300
  lr: 1.0e-3
  batch_size: 64

finetune:
  epochs: 100
  lr: 1.0e-3
  batch_size: 64

schemes:
  run: [original, data_added, random, robust, robust_pgd]
  n_added: null          # = n_train: each of Data Added, Random, Robust adds 500 examples

random:                  # the Random scheme's noise (its training is finetune's)
  noise_std: 1.0
  noise_channels: all    # the paper: noise on every history channel ("adversary" would match the adversary's)

evaluation:
  conditions: [original, ood, adversarial, attack]
  include_perturbation_penalty: false
  ci: t
  alternative: two-sided
  n_trajectories: 3

equilibrium:
  enabled: true
  n_samples: 500

checkpoint:
  every_s: 180
