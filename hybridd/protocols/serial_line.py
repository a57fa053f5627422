"""Facts of the serial line shared by both protocols."""


def byte_ns(baudrate: int) -> int:
    """Wire time of one byte at 8N1 (start, 8 data, stop: 10 bits), nanoseconds."""
    return round(10e9 / baudrate)
