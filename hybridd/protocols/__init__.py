"""Sans-I/O implementations of the device protocols.

Each protocol package holds both sides of its wire: the host side (decoder of
device output, encoder of commands, start-up sequence) and the device side
(command parser and record encoder, used by the emulator). Nothing here reads
a port, a clock or a thread; time comes in with the bytes.
"""
