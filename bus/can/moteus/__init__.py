"""The moteus multiplex register protocol on CAN-FD: codec, the port logic of servos and
client (no DBC: the payload is a register stream)."""
