"""``topto-sarsa``: the paper's TOPTO-SARSA (Algorithm 3), faithful.

Differences from classical SARSA (paper Sec. IV-A):

- exploitation takes the greatest pseudo-velocity in range, not the greatest Q
  (eq. 6), and the goal whenever it is in range;
- a failed episode adds ``ρ^(k−i) R`` to ``Q(S_i, A_i)`` of every step i (eq. 7).
  Faithful to the paper, this also marks actions that could still reach the goal;
  it converges about 2% above the grid optimum (DESIGN.md §1 pitfall 5).
"""

from __future__ import annotations

from topto.learners import _kernels as K
from topto.learners.sarsa import SarsaLearner

__all__ = ["ToptoSarsaLearner"]


class ToptoSarsaLearner(SarsaLearner):
    """TOPTO-SARSA with the paper's parameters γ = α = ρ = 0.8, ε = 0.4 by default.

    Args:
        rho: Penalty discount factor ρ, 0 ≤ ρ < 1 (paper: 0.8).
        (others as :class:`~topto.learners.sarsa.SarsaLearner`)
    """

    name = "topto-sarsa"
    _mode = K.MODE_TOPTO
    _backprop = True
