"""CAN hardware-in-the-loop: the motor emulator and the controller node as two
processes over a python-can bus (docs/hil.md, docs/protocol.md)."""
