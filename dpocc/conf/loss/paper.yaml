# L = L_d + alpha * L_f (docs/decisions.md, "Loss"; dpocc/losses.py).
alpha: 10.0                    # paper, IV-B: alpha = 10, chosen on validation
masked_weight: 0.0             # optional masked term for networks without a dynamic output
# null: L_d sums over the grid's cells (the paper's, whose alpha = 10 was chosen on 128 x 128);
# N: L_d's sum rescaled to N cells, L_d * N / (H W); 16384 keeps the paper's balance between
# L_d and L_f on any grid (dpocc/losses.py; docs/double_prong.md, "Loss balance").
dynamic_cells: null
train_fusion_normalized: false # the paper (IV-B) trains the fusion unnormalized
eval_fusion_normalized: true   # ... and renormalizes by 1 - K for evaluation
