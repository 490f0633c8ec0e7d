# SimVP with the gSTA translator (Tan et al. 2022), OpenSTL's SimVP_Model with model_type gSTA,
# recurrent-free: 5 frames in, 5 out per call (docs/models.md, "SimVP and TAU"). Paper size for
# the 128 x 128 grid: 1,752,898 parameters, 8.0 GFLOP per call (docs/models.md gives the choice
# of hid_S, hid_T, N_S, N_T). size=demo 127,762, size=tiny 38,010.
_target_: dpocc.models.SimVP
frames: 5                         # frames per call (OpenSTL's pre_seq_length): the paper's 5 inputs
height: null                      # null: the dataset's grid (the weights do not depend on it)
width: null
# OpenSTL's hyperparameters, under its names
hid_S: 32                         # encoder / decoder channels (OpenSTL default 16)
hid_T: 128                        # translator channels (default 256); its input is frames * hid_S
N_S: 4                            # encoder layers: 2 of stride 2, latent grid H / 4 (default 4)
N_T: 4                            # translator blocks (default 4)
model_type: gSTA
mlp_ratio: 8.0
drop: 0.0
drop_path: 0.0
spatio_kernel_enc: 3
spatio_kernel_dec: 3
# How outputs are fed back when extrapolating: block (OpenSTL's: 5 -> 5 -> 5 -> 5) or step (one
# frame at a time from the latest 5). docs/decisions.md, "SimVP and TAU".
rollout: block
channels_last: true               # execution only: NHWC convolutions, same function
checkpoint: false                 # execution only: recompute each call in the backward pass
# Output head: residual (default) corrects the log-masses of the latest frame and starts as
# persistence, never stuck at zero gradient; paper is the authors' relu/clip projection of the raw
# output, kept for comparison (docs/models.md, "Output head").
output: residual
