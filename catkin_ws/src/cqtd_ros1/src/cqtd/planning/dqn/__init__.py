"""``dqn``: the learned baseline of Table I (the paper's ref. [12]), split by concern:

    actions.py   the discrete team-frame actions (``Action``, ``N_ACTIONS``, ``N_FEATURES``)
    mdp.py       the MDP shared by training and planning: states, successors, observations,
                 the goal snap (``MDPConfig``)
    network.py   the Q-network (``NetworkConfig``, ``QNetwork``, ``patch_tensor``)
    folder.py    the model folder (``DQNConfig``, ``save_model``, ``load_model``,
                 ``DQNModelError``)
    planner.py   the planner: a greedy rollout of the Q-network (``DQNPlanner``)

Training: ``cqtd.learning.dqn_train`` (``cqtd train-dqn``).
"""
