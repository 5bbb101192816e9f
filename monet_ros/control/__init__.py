"""The conventional controller and the hybrid arbiter: pure pursuit, obstacle rules, hand-over.

ROS-free (docs/control.md). Imports only the foundation and navigation; the controller and
arbiter nodes are thin layers over it.
"""
