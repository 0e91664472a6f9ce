"""A discounted linear-quadratic problem whose cost-to-go and optimal gain are known in
closed form (the Riccati recursion): the yardstick of the cost-to-go's tests."""

from __future__ import annotations

import numpy as np

GAMMA = 0.9
A = np.array([[1.0, 0.2], [-0.3, 0.9]])
B = np.array([[0.0], [0.5]])
Q_TERMS = (((1.0, 0.0), 1.0), ((0.3, 1.0), 0.5))
"""State terms (coefficients, weight): Q = sum w c c^T on the next state."""
R_COST = 0.4
"""Action cost R a^2, as the eq. (3) term of a reinforcement unit r = a with target 0."""


def q() -> np.ndarray:
    """Q of the stage cost s'^T Q s'."""
    return sum(w * np.outer(c, c) for c, w in Q_TERMS)


def riccati() -> tuple[np.ndarray, np.ndarray]:
    """P of J(s) = s' P s and the LQR gain K (a = -K s) for the cost R a^2 + s'^T Q s' of
    each step, discounted by GAMMA: J(s) = min_a R a^2 + s'^T (Q + gamma P) s'."""
    P = np.zeros((2, 2))
    for _ in range(2000):
        M = q() + GAMMA * P
        K = np.linalg.solve(R_COST + B.T @ M @ B, B.T @ M @ A)
        P = A.T @ M @ A - A.T @ M @ B @ K
    return P, K
