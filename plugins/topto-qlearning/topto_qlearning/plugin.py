"""The plugin module named by the ``topto`` entry point: one hook, one learner."""

from topto import hookimpl


@hookimpl
def register_learners(register):
    # A "module:attribute" target: numba and the kernels are imported only when
    # someone uses --learner q-learning.
    register("q-learning", "topto_qlearning.learner:QLearner",
             summary="tabular Q-learning, backward replay, optimistic start (plugin)")
