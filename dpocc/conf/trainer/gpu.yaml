defaults:
  - cpu
accelerator: gpu
devices: 1
# auto: bf16-mixed where the GPU supports bf16 (Ampere and newer), 32-true elsewhere
# (dpocc/precision.py); or any Lightning value (16-mixed for a V100, ...).
precision: auto
