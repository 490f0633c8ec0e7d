# Stage 2 (SPEC section 6): 5 input frames, the next 15 (1.5 s) predicted recursively.
# Start it from a stage-1 checkpoint: init_from=<run>/checkpoints/last.ckpt
name: recursive
sequence_length: 20   # SPEC section 4
extrap_start: 5       # SPEC section 4: the first 5 frames are input
lr: 1.0e-5            # SPEC section 6: paper and code agree on 1e-5 for stage 2
max_epochs: 60        # SPEC section 6
