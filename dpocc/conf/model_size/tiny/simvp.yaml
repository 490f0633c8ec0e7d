# @package model
# size=tiny of SimVP (paper: hid_S 32, hid_T 128); the same depth (N_S, N_T).
hid_S: 4
hid_T: 16
