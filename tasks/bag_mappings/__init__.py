"""Bundled ROS bag topic mappings."""
