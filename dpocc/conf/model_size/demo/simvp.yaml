# @package model
# size=demo of SimVP (paper: hid_S 32, hid_T 128); the same depth (N_S, N_T), so the
# same downsampling. hid_T stays 0.8 of the translator's input frames * hid_S, as at the paper size.
hid_S: 8
hid_T: 32
