"""The simulated car: corridor worlds, camera and LiDAR rendering, vehicle, expert, scenarios."""
