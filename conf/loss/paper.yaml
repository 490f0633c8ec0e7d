# L = L_d + alpha * L_f (SPEC section 6, dpocc/losses.py).
alpha: 10.0                    # SPEC section 6: alpha = 10, chosen on validation in the paper
masked_weight: 0.0             # optional masked term for networks without a dynamic output
train_fusion_normalized: false # SPEC section 2: the paper trains the fusion unnormalized
eval_fusion_normalized: true   # ... and renormalizes by 1 - K for evaluation
