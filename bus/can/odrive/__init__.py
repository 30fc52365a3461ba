"""ODrive CANSimple: codec, DBC (and its generator), the port logic of axes and client."""
