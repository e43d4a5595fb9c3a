# ARIMA closed loop without the window confound (design §7.2, §7.6): arima_quick's set-up with
# every series started at its stationary mean (dataset.s0: stationary), so the windows a
# forecaster sees at every closed-loop step come from the distribution it was trained on, scored
# on the closed-loop conditions, clean and attacked at every replanning step (design §7.3).
#
#   robustgame run configs/arima_closed_loop.yaml --out runs/arima_closed_loop
#   robustgame sweep configs/arima_closed_loop.yaml --seeds 0-9 --out runs/arima_closed_loop_sweep
#
# No hyperparameter here was chosen for this configuration (they are arima_quick's); the one choice,
# robust_pgd_added among the schemes, was made on validation scores of development seeds (below).
# Ten seeds: docs/sweeps/summary_arima_closed_loop.md (design §7.6 is not reached: docs/reproduction.md).
name: arima_closed_loop
seed: 0
device: cpu
dtype: float32

dataset:
  name: arima
  # s_{t+1} = mu + alpha s_t + beta w_{t-1} + w_t, mu, alpha, beta ~ U(ranges) per series, s_0 = 1,
  # H = F = 25 (T = 50); sigma 0.01 (train/test/extra), 0.05 (OoD). alpha < 0.9 keeps the levels
  # mu/(1 - alpha) within [0, 10] (the lab's earlier alpha ~ U(0, 1) spreads them by orders of magnitude).
  n_train: 500
  n_test: 250
  n_ood: 250
  n_extra: 500           # fresh training-distribution draws for the Data Added scheme
  sigma: 0.01
  sigma_ood: 0.05
  alpha_range: [0.0, 0.9]
  s0: stationary         # every series starts at mu/(1 - alpha): no transient from s_0 = 1 in any window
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
  iterations: 300        # (the paper-size run, configs/arima.yaml, plays 500 on 8x the data)
  batch_size: null       # full batch, as in the paper
  tol: null              # always play all iterations (gradient norms are logged and checked after)
  scale_by_std: true     # norms of J in units of the training data's std

pgd:                     # the robust_pgd scheme (design §6): the forecaster against the per-sample inner max
  # iterations and lr were chosen on the validation score alone over development seeds 10-12 that
  # no reported run uses: of lr 1e-3/2e-3/4e-3 x 300/600 iterations, lr 2e-3 for 600 scored best
  # (0.2557 against 0.2704 for the earlier 1e-3 for 300, whose score was still falling)
  iterations: 600          # forecaster Adam steps from the pre-trained forecaster (early stopping may end it sooner)
  lr: 2.0e-3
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

closed_loop_attack:      # closed_loop_attack(_ood): the observed window attacked at every replanning step
  objective: episode     # the K windows' perturbations chosen together for the episode's cost
  steps: 20
  restarts: 1
  norm: sign
  step_size: null

selection:               # keep the game iterate that is best on validation data (never the test set)
  data: {split: extra, dataset: {seed: 1000, n_extra: 250}}   # a fresh draw of the training distribution
  every: 25
  attack_steps: 10       # validation score = clean cost + cost under a 10-step attack
  patience: 8            # stop after 8 checks (200 steps) without a better score: the kept iterate is the best either way

pretrain:                # MSE on the original training set; every scheme starts here
  epochs: 300            # 600 Adam steps on 500 series (the paper-size run: 100 epochs = 1600 steps)
  lr: 1.0e-3
  batch_size: 256

finetune:                # MSE fine-tuning of the baselines on their own training sets
  epochs: 50
  lr: 1.0e-3
  batch_size: 256

robust_process:          # the forecaster against the per-sample inner max over the innovations (design §7.4)
  budget: l2             # ||dw||_2 <= radius * sigma * sqrt(H + F - 1) per window (sigma = 0.01, the training noise)
  # chosen on development seeds 10-12 only (their test series come from the training distribution;
  # no reported number comes from them, no OoD series was run): the r of {0.5, 1, 2, 4} with the
  # lowest mean closed-loop score, clean regret plus regret under closed_loop_attack (the validation
  # score's two terms, in closed loop), among those whose open-loop clean cost is within 10 % of
  # Original's: 0.1734, 0.1770, 0.1903, 0.2140 (docs/reproduction.md, "Closed loop without the
  # confound", says why arima_process's rule, which picked r = 4 here, was set aside)
  radius: 0.5
  iterations: 500        # arima_process's settings, none chosen for this configuration
  lr: 2.0e-3
  steps: 5
  restarts: 0
  step_size: null
  batch_size: null       # full batch, as robust_pgd here
  validation: process    # model selection: clean + cost under a selection.attack_steps-step process attack

robust_union:            # the forecaster against both: the history box (pgd's attack) and the ball above (design §7.4)
  # nothing chosen for it: robust_pgd's forecaster steps, the two attacks as their schemes run them,
  # the mean of each attacked row's two costs (the default; docs/reproduction.md)
  iterations: 600
  lr: 2.0e-3
  batch_size: null
  combine: mean

schemes:
  # robust_union is this configuration's closed-loop robust scheme (design §7.6), named before any
  # reported seed ran with it or with robust_process at r = 0.5: on the development seeds
  # robust_process lost to Original under the closed-loop attack (seed 11), and on seeds 0-9
  # robust_pgd had lost to Data Added on OoD series, so neither threat model alone covers both
  # robust_process (the process-level threat model, design §7.4) joined after the ten seeds of the
  # other four schemes missed §7.6 on OoD series; its radius was chosen on development seeds
  # (above) before any reported seed was run with it, but seed 0 had been run once with r = 1
  # beside the Oracle (docs/reproduction.md says what that run showed)
  # robust_pgd_added (the per-sample inner max on Data Added's fresh draws too) is the closed-loop
  # robust scheme: chosen over robust_pgd alone by the rule "the lower mean validation score on
  # development seeds 10-12" (0.2756 against 0.2777; docs/reproduction.md, "Closed loop without the
  # confound"), before any reported seed was run with it
  run: [original, data_added, random, robust_pgd, robust_pgd_added, robust_process, robust_union]
  n_added: null          # = n_train: Data Added, Random and Robust each add 4000 examples

random:                  # the Random scheme's noise (its training is finetune's)
  noise_std: 1.0         # Random: unit-variance noise on the normalised histories (design §4)
  noise_channels: all

evaluation:
  conditions: [original, ood, attack, closed_loop, closed_loop_ood, closed_loop_attack, closed_loop_attack_ood]
  extra: {}

  include_perturbation_penalty: false
  ci: t
  alternative: two-sided
  n_trajectories: 3
  closed_loop_steps: null # K receding-horizon steps of closed_loop(_ood) episodes (null: F = 25)

equilibrium:
  enabled: true
  n_samples: 256

checkpoint:
  every_s: 60
