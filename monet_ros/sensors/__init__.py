"""Sensor capture and the one image-preprocessing function shared by inference and datasets."""
