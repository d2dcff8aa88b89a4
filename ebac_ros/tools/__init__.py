"""Command-line tools of ebac_ros: reproduce, demo and analyze."""
