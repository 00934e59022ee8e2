"""What the drone sees: batched ray-cast z-depth of primitive scenes, its camera, and a MuJoCo reference."""
