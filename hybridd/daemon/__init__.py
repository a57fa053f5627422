"""`hybridd run`: the service that reads the ports, runs the tracker and publishes poses."""
