# Stage 2 (docs/decisions.md, "Two stages"): 5 input frames, the next 15 (1.5 s) predicted
# recursively. Start it from a stage-1 checkpoint: init_from=<run>/checkpoints/last.ckpt
name: recursive
sequence_length: 20   # paper, IV-B
extrap_start: 5       # paper, IV-B: the first 5 frames are input
lr: 1.0e-5            # paper and code agree on 1e-5 for stage 2
max_epochs: 60        # paper, IV-B
