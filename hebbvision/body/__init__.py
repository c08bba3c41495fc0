"""The rigid body: SE(3) geometry (quaternions, exponential maps, random poses) and its dynamics."""
