"""rosbag2 reading, writing and replay pacing on the pure-Python rosbags library."""
