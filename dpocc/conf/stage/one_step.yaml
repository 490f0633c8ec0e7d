# Stage 1 (docs/decisions.md, "Two stages"): teacher forcing, every frame predicted 0.1 s ahead
# from true history.
name: one_step
sequence_length: 20   # paper, IV-B: 20 frames = 2 s at 10 Hz
extrap_start: null    # no recursion
lr: 1.0e-4            # the authors' code uses 1e-4 in stage 1 (paper text: 1e-5)
max_epochs: 60        # paper, IV-B: 60 epochs x 2000 samples
