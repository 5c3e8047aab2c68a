"""What a planner imports: the clients, the forecast geometry and separation, the Foxglove view and the ROS 2 bridge."""
