"""The leader site: the 2-DOF manipulator, its controller and its process."""
