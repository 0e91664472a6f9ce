"""Simulators and their client: they reach the planner only over HTTP and WebSocket."""
