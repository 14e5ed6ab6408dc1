"""`vlash eval`: a checkpoint on any gymnasium env, across modes x delays x horizons."""
