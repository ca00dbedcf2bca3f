# @package _global_
# The λ_ARD grid of docs/paper.md: violin-train-m -m hparams_search=lambda_grid
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      model.lambda_ard: 0,0.1,0.3,1,3
