# ARIMA at the paper's sizes with the process-level threat model (design §7.4): configs/arima.yaml
# with the robust_process scheme (the forecaster against a per-sample adversary on the innovations
# of history and future together) and the process_attack condition, beside Original, Random and
# Robust (PGD). Exploratory; docs/reproduction.md reports it ("A process-level threat model").
#
#   robustgame run configs/arima_process.yaml --out runs/arima_process
#
# Every component is named as registered (robustgame list); every key can be overridden on the
# command line, e.g. `game.iterations=100 forecaster.hidden_size=32`.
name: arima_process
seed: 0
device: cpu
dtype: float32

dataset:
  name: arima
  # s_{t+1} = mu + alpha s_t + beta w_{t-1} + w_t, mu, alpha, beta ~ U(ranges) per series, s_0 = 1,
  # H = F = 25 (T = 50); sigma 0.01 (train/test/extra), 0.05 (OoD). alpha < 0.9 keeps the levels
  # mu/(1 - alpha) within [0, 10] (the lab's earlier alpha ~ U(0, 1) spreads them by orders of magnitude).
  n_train: 4000
  n_test: 1000
  n_ood: 1000
  n_extra: 4000          # fresh training-distribution draws for the Data Added scheme
  sigma: 0.01
  sigma_ood: 0.05
  alpha_range: [0.0, 0.9]
  # the "real" split: windows of the real series bundled with statsmodels, rescaled to training levels

forecaster:
  name: mlp              # the paper's: Linear -> ReLU -> Linear on the flattened history
  hidden_size: 64
  num_layers: 2

adversary:
  name: mlp              # the paper's; its last layer starts at zero (no perturbation at first)
  hidden_size: 64
  num_layers: 2
  # Bound on each perturbed value, |delta| < bound * std of the training histories (a scaled tanh;
  # the paper has no bound). Our addition, because with lambda_f = lambda_a and H = F the adversary's
  # best response is unbounded against any forecaster whose forecast moves one-for-one with the
  # history's level: without it the game diverged on arima_quick (J swinging between -18 and +28,
  # gradient norms ~100 after 150 iterations, Synthetic Adversarial costs 160-190 for every scheme;
  # docs/reproduction.md). 0.05 std = 0.053 in series units, about one OoD innovation (sigma 0.05):
  # the adversary may move each history step by about as much as the OoD noise does.
  bound: 0.05

controller:
  # Reading of the paper's "A = C = Q = R = 1, B = -1" (design §1): the forecast is the reference the
  # state tracks and does NOT enter the dynamics (E = 0, C = 1):
  #     x_{t+1} = x_t - u_t,   cost sum_t (x_t - r_t)^2 + u_t^2,   x_0 = 1.
  # Why not the lab's earlier x_{t+1} = x_t - u_t + s_{t+1} (E = 1)? There the optimal plan nearly
  # cancels the exogenous input whatever the forecast says (u_t ~ x_t), so the regret barely depends
  # on the forecast and the game has little to play for; with E = 0 every forecast error changes the
  # plan, which is what "the forecaster provides the MPC controller with a forecast to track" (§IV) says.
  name: mpc_native
  A: [[1.0]]
  B: [[-1.0]]
  Q: [[1.0]]
  R: [[1.0]]
  # Box constraints (paper §IV: "u_min <= u_t <= u_max, x_min <= x_t <= x_max"; values are ours):
  # |u| <= 1 binds while the state climbs from x_0 = 1 to the series' level (up to ~9); the state box
  # [-2, 12] contains every series of every split, so it only guards against wild forecasts.
  u_min: [-1.0]
  u_max: [1.0]
  x_min: [-2.0]
  x_max: [12.0]

solver:
  name: alternating_adam # the paper's: a forecaster Adam step, then an adversary Adam step
  lr_min: 1.0e-3
  lr_max: 1.0e-3

game:
  lambda_f: 2.0
  lambda_a: 2.0
  iterations: 500        # the paper reports an LNE after about 500 iterations
  batch_size: null       # full batch, as in the paper
  tol: null              # always play all iterations (gradient norms are logged and checked after)
  scale_by_std: true     # norms of J in units of the training data's std

pgd:                     # the robust_pgd scheme (design §6): the forecaster against the per-sample inner max
  # iterations and lr were chosen on the validation score alone (clean + 10-step attack on the
  # selection split), over development seeds 10-12 that no reported run uses: of lr 1e-3/2e-3/4e-3
  # x 500/1000 iterations (and a cosine schedule), lr 2e-3 for 1000 scored best, 0.2681 against
  # 0.2856 for the earlier 1e-3 for 500, whose validation score was still falling (docs/reproduction.md)
  iterations: 1000         # forecaster Adam steps from the pre-trained forecaster (early stopping may end it sooner)
  lr: 2.0e-3
  steps: 7               # K projected sign-gradient ascent steps on J per outer step, random start
  step_size: null        # 2.5 * bound / K (Madry et al.)
  restarts: 1
  batch_size: 1000       # rows per outer step (of 8000): a compute choice made before any result was seen;
                         # each step then costs what a full-batch step of arima_quick does

attack:                  # the `attack` condition: a fresh per-sample attack on each frozen forecaster
  objective: reported    # maximise the cost the table reports (penalty-free); `penalised`: J_i, then reported
  members: [sign, l2, random_search, transfer]   # every sample keeps the worst case over the ensemble
  steps: 50              # PGD (sign, l2) in the box |delta| <= adversary.bound * sigma_H
  restarts: 2            # per PGD member
  step_size: null
  queries: 100           # the gradient-free random search's evaluations per sample

selection:               # keep the game iterate that is best on validation data (never the test set)
  data: {split: extra, dataset: {seed: 1000, n_extra: 1000}}   # a fresh draw of the training distribution
  every: 25
  attack_steps: 10       # validation score = clean cost + cost under a 10-step attack
  patience: 8            # stop after 8 checks (200 steps) without a better score: the kept iterate is the best either way

pretrain:                # MSE on the original training set; every scheme starts here
  epochs: 100
  lr: 1.0e-3
  batch_size: 256

finetune:                # MSE fine-tuning of the baselines on their own training sets
  epochs: 50
  lr: 1.0e-3
  batch_size: 256

robust_process:          # the forecaster against the per-sample inner max over the innovations (design §7.4)
  budget: l2             # ||dw||_2 <= radius * sigma * sqrt(H + F - 1) per window (sigma = 0.01, the training noise)
  radius: 1.0            # chosen on development seeds 10-12 by validation alone (docs/reproduction.md)
  iterations: 500        # forecaster Adam steps (early stopping may end it sooner); half robust_pgd's, for time
  lr: 2.0e-3             # robust_pgd's
  steps: 5               # ascent steps per outer step, from the two constant starts (+-radius at every step)
  restarts: 0            # random starts besides them
  step_size: null        # the radius (l2)
  batch_size: 1000       # rows per outer step (of 8000), as robust_pgd
  validation: process    # model selection: clean + cost under a selection.attack_steps-step process attack

process_attack:          # the `process_attack` condition: a fresh attack on each frozen forecaster's innovations
  budget: l2
  radius: 1.0            # the budget robust_process trains in
  steps: 50
  restarts: 2            # random starts besides the two constant ones

schemes:
  run: [original, random, robust_pgd, robust_process]
  n_added: null          # = n_train: Data Added, Random and Robust each add 4000 examples

random:                  # the Random scheme's noise (its training is finetune's)
  noise_std: 1.0         # Random: unit-variance noise on the normalised histories (design §4)
  noise_channels: all

oracle:
  data: {split: ood, dataset: {seed: 1001, n_ood: 8000}}   # headroom: trained on the shifted distribution

evaluation:
  conditions: [original, ood, attack, process_attack]
  extra:                 # named extra test sets, scored and compared like the others
    noisier: {split: ood, dataset: {sigma_ood: 0.1, seed: 123}}
    heavier_ma: {split: test, dataset: {beta_range: [1.0, 1.5], seed: 124}}

  include_perturbation_penalty: false
  ci: t
  alternative: two-sided
  n_trajectories: 3
  closed_loop_steps: null # K receding-horizon steps of closed_loop(_ood) episodes (null: F = 25)

equilibrium:
  enabled: false         # the per-sample check of robust_pgd is reported for configs/arima.yaml
  n_samples: 1000

checkpoint:
  every_s: 180
