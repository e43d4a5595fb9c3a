# Lane change with a forecaster that predicts the residual on a constant-velocity prior (issue 18).
#
#   robustgame run configs/lane_change_residual.yaml --out runs/lane_change_residual
#
# The shipped lane change (configs/lane_change.yaml; its comments say what each setting is), with
# three changes:
#  * forecaster: `residual`. The forecast is the ego's last observed state rolled out at constant
#    velocity (prior `constant_velocity`: px, py move on at vx, vy for dt = 0.1 s a step; vx, vy
#    hold), plus an MLP's correction in units of the future's std. The MLP's last layer starts at
#    zero, so the forecaster starts as the prior. The OoD set is a speed shift (every speed above
#    35 m/s, training below): the prior extrapolates to any speed, the MLP only corrects it.
#  * adversary: bounded, |delta| <= 0.3 sigma_H on the other car's four channels (design §6; the
#    unbounded lane game is ill-posed: its best response need not exist).
#  * schemes: also `robust_pgd`, the forecaster trained against the per-sample inner maximisation
#    over that box (design §6), and the `attack` condition that measures robustness; and
#    `robust_pgd_added`, the same training with Data Added's 500 fresh trials as the rows it
#    attacks. The OoD set is a speed shift, and Data Added's edge there is the wider speed range
#    of its extra trials, which no history perturbation supplies: this scheme has both.
name: lane_change_residual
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
  name: residual
  prior: constant_velocity  # reads dt and the channel names from the dataset (DatasetInfo)
  inner: mlp                # the correction; the remaining keys are the MLP's
  # The MLP sees the history in the ego's frame, moving at its last velocity (positions from the
  # ego's rolled-back position, velocities from its velocity): a speed every car shares does not
  # reach it, so the faster OoD road is no extrapolation for it. Absolute inputs put the OoD
  # speeds outside the MLP's training range, and its correction made the prior worse there (on
  # probe seed 24 the absolute Robust (PGD) cost 3555 on OoD against 20.4 relative). Validation
  # (development seeds 10-12) agreed: 66.17 / 54.30 against 71.81 / 59.26 for robust_pgd /
  # robust_pgd_added (docs/reproduction.md).
  inputs: relative
  hidden_size: 128
  num_layers: 2

adversary:
  name: mlp
  hidden_size: 128
  num_layers: 2
  bound: 0.3                # |delta| <= 0.3 sigma_H per channel, on the other car's channels only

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
  # 1400 rather than 700, chosen on the validation score alone over development seeds 10-12:
  # robust_pgd_added's best iterate scored 3.6 % better (it was still improving at 700), and
  # robust_pgd stops early either way (its score 0.2 % better)
  iterations: 1400         # forecaster Adam steps from the pre-trained forecaster (early stopping may end it sooner)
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
  run: [original, data_added, random, robust, robust_pgd, robust_pgd_added]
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
