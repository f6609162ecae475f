"""rclpy nodes of wavedriver_sim: thin adapters over the physics library."""
