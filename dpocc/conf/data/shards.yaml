# eOGM windows written by `python -m dpocc.generate` (dpocc/shards/ format).
_target_: dpocc.data.OccupancyDataModule
root: data/sim
batch_size: 16          # the released code's (docs/decisions.md, "Optimizer and schedule")
eval_batch_size: null   # defaults to batch_size
samples_per_epoch: 2000 # paper, IV-B: 2000 training windows drawn per epoch
num_workers: 2
pin_memory: null        # null: pin when CUDA is available
seed: ${seed}
# null: every validation window. The paper validates on 780 windows, the released code on the
# first 780 (experiment=paper; docs/decisions.md, "Validation and test windows").
val_limit: null
