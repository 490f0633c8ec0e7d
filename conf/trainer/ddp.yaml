# All visible GPUs of one machine. Refused inside a Hydra multirun (see dpocc/train.py).
defaults:
  - gpu
devices: -1
strategy: ddp
