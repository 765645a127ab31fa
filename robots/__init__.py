"""The robot side: the simulated cart today, adapters for real robots (ROS 2). Not a client of the service."""
