"""The follower site: the skid-steering robot, its observer and controller, and its process."""
