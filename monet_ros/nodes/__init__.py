"""Thin rclpy nodes, one per file, and the message conversions they share."""
