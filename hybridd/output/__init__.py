"""What hybridd publishes: key expressions, pose payloads, the Zenoh session."""
