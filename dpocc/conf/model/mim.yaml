# MIM baseline (Wang et al. 2019) reduced to 3 layers (paper section IV-B; 6.8M parameters in the
# paper's table): one ST-LSTM layer, then 2 MIM blocks, 32 channels, 3x3 filters, full resolution,
# 128 x 128 grid: 6,873,570 parameters as released (+1.1%), 6,938,914 with the printed equations
# (+2.0%); the per-pixel peephole weights of MIM-N and MIM-S (12 * 32 * 128 * 128) are most of
# them. size=demo (hidden 8, on the 32 x 32 grid of make demo): 135,546 released, 139,786 printed.
_target_: dpocc.models.MIM
height: 128                       # grid cells; must match the data grid
width: 128
n_layers: 3
hidden_channels: 32
kernel_size: 3
# released: the authors' released equations (shared x-weights, output gates read the incoming
# memory, MIM-N convolves its own output, layer 3's MIM-N reads layer 2's); paper: the printed
# equations. docs/models.md, "MIM".
variant: released
channels_last: true               # execution only: NHWC convolutions, same function
# Execution only: recompute each step in the backward pass; keeps the batch-4 CPU peak well under
# 12 GB (a public port needs 22 GB; docs/decisions.md, "Memory of the recurrent baselines";
# docs/models.md, "Memory").
checkpoint: true
# Output head: residual (default) corrects the log-masses of the latest frame and starts as
# persistence, never stuck at zero gradient; paper is the authors' relu/clip projection of the raw
# output, kept for comparison (docs/models.md, "Output head").
output: residual
