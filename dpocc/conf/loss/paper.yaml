# L = L_d + alpha * L_f (docs/decisions.md, "Loss"; dpocc/losses.py).
alpha: 10.0                    # paper, IV-B: alpha = 10, chosen on validation
masked_weight: 0.0             # optional masked term for networks without a dynamic output
train_fusion_normalized: false # the paper (IV-B) trains the fusion unnormalized
eval_fusion_normalized: true   # ... and renormalizes by 1 - K for evaluation
