"""Adapters to the RL and MARL libraries; each module needs its library, imported on use.

- :mod:`posc_env.rl.sb3` -- stable-baselines3: the VecEnv over all agents, the checkpoint format
  (:func:`~posc_env.rl.sb3.load_checkpoint`, no pickle read) and the learned policy;
- :mod:`posc_env.rl.vecenv` -- :func:`~posc_env.rl.vecenv.sb3_vec_env`, the VecEnv over
  :func:`~posc_env.envs.vector.vector_env` copies;
- :mod:`posc_env.rl.torchrl` -- TorchRL: a documented agent grouping and a native batched env;
- :mod:`posc_env.rl.rllib` -- RLlib: the env as ``ParallelPettingZooEnv`` and a policy mapping.
"""
