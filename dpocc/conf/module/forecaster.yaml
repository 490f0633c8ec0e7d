# The LightningModule (dpocc.forecaster.OccupancyForecaster), built with hydra.utils.instantiate:
# every value comes from its one home (stage, loss, model, the top level); only the optimizer's
# own settings and the scheduler live here. Not recursive: the module keeps the network's and
# the optimizer's configs, so that a checkpoint alone rebuilds it.
_target_: dpocc.forecaster.OccupancyForecaster
_recursive_: false
net: ${model}
sequence_length: ${stage.sequence_length}
extrap_start: ${stage.extrap_start}
alpha: ${loss.alpha}
masked_weight: ${loss.masked_weight}
dynamic_cells: ${loss.dynamic_cells}
train_fusion_normalized: ${loss.train_fusion_normalized}
eval_fusion_normalized: ${loss.eval_fusion_normalized}
figure_every_n_epochs: ${figure_every_n_epochs}
optimizer:
  # Adam (docs/decisions.md, "Optimizer and schedule"), called with the parameters
  _target_: torch.optim.Adam
  _partial_: true
  lr: ${stage.lr}
  weight_decay: 0.0
# null: a constant learning rate (the paper's). Or a partial scheduler, stepped every epoch, e.g.
#   module.scheduler='{_target_: torch.optim.lr_scheduler.CosineAnnealingLR, _partial_: true, T_max: ${stage.max_epochs}}'
scheduler: null
