"""The paper's metrics and statistics (pure numpy/scipy: no pybullet, no torch)."""
