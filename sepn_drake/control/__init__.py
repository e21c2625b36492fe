"""Control: Algorithm 1 as Drake systems (the pose encoder and controllers), its step, the
MPC planners, the servo's models, runtimes and settings."""
