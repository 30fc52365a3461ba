"""The APAC drive protocol on CAN: codec, DBC (and its generator), ports."""
