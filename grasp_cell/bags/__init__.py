"""rosbag2 bags of the cell: recording its topics and reading them back as transitions."""
