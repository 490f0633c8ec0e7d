# eOGM windows written by `python -m dpocc.generate` (dpocc/shards.py format).
_target_: dpocc.data.OccupancyDataModule
root: data/sim
batch_size: 16          # SPEC section 6 [code]
eval_batch_size: null   # defaults to batch_size
samples_per_epoch: 2000 # SPEC section 6 [paper]: 2000 training windows drawn per epoch
num_workers: 2
pin_memory: null        # null: pin when CUDA is available
seed: ${seed}
val_limit: null         # the paper validates on the first 780 windows (SPEC section 4)
