"""The paper's experiments, the suite against TD-MPC2, and the yardsticks that bound them.

Each runs real simulators (`sims`) against the service through the client, and writes its
results and figures under runs/.
"""
