"""Everything that talks to PyBullet: world, cell (arm, gripper, camera), scenes, attempts."""
