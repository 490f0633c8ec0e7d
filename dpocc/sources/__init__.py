"""Sensor sources: everything that yields :class:`dpocc.sources.frame.Frame` records."""

from dpocc.sources.frame import Boxes, Frame, LidarCalibration, ObjectType, range_image_to_points

__all__ = ["Boxes", "Frame", "LidarCalibration", "ObjectType", "range_image_to_points"]
