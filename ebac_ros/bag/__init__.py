"""Reading, writing and recovering rosbag2-compatible MCAP bags."""
