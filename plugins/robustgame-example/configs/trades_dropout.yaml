# The plugin's scheme and condition in a run of robustgame, on a small ARIMA problem:
#   robustgame run plugins/robustgame-example/configs/trades_dropout.yaml --out runs/trades
#   robustgame sweep plugins/robustgame-example/configs/trades_dropout.yaml --seeds 0-2 --out runs/trades_sweep
# (with the plugin installed: pip install ./plugins/robustgame-example). Nothing in robustgame
# names `trades` or `sensor_dropout`: they are registered by this plugin, and their options are
# their own sections below.
name: trades_dropout
seed: 0
dataset: {name: arima, n_train: 200, n_test: 100, n_ood: 100, n_extra: 200, sigma: 0.01, sigma_ood: 0.05,
          alpha_range: [0.0, 0.9]}
forecaster: {name: mlp, hidden_size: 32, num_layers: 2}
adversary: {name: mlp, hidden_size: 32, num_layers: 2, bound: 0.05}   # the threat model: |delta| <= 0.05 sigma_H
controller: {name: mpc_native, A: [[1.0]], B: [[-1.0]], Q: [[1.0]], R: [[1.0]], u_min: [-1.0], u_max: [1.0],
             x_min: [-2.0], x_max: [12.0]}
solver: {name: alternating_adam}
game: {lambda_f: 2.0, lambda_a: 2.0}
pretrain: {epochs: 100, batch_size: 128}
finetune: {epochs: 20, batch_size: 128}
selection:
  data: {split: extra, dataset: {seed: 1000, n_extra: 100}}
  every: 20
  attack_steps: 5

schemes:
  run: [original, random, robust_pgd, trades]

pgd: {iterations: 120, lr: 2.0e-3, steps: 5}
trades:                  # the plugin's scheme: clean J plus beta times the attacked-minus-clean gap
  beta: 0.5
  iterations: 120
  lr: 2.0e-3
  steps: 5
  diagnostic_steps: 30

evaluation:
  conditions: [original, ood, attack, sensor_dropout]
attack: {steps: 30, restarts: 1}
sensor_dropout:          # the plugin's condition: a share of history steps lost, the last value held
  rate: 0.3

equilibrium: {n_samples: 64}
checkpoint: {every_s: 30}
