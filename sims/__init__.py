"""Simulators: the arm-ball domain, the Gymnasium adapter, and the loop that steps a task
through the service (`worldplan run`). They reach the planner only through `client`."""
