"""Recording a live session and replaying it offline."""
