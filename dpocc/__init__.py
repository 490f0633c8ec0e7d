"""dpocc: spatiotemporal occupancy prediction with evidential grids and double-prong ConvLSTMs."""

__version__ = "0.1.0"
