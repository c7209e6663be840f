"""Adapters to the RL and MARL libraries; each module needs its library, imported on use.

- :mod:`posc_env.rl.sb3` -- stable-baselines3: :class:`~posc_env.rl.sb3.SharedPolicyVecEnv`, the
  one VecEnv (over vector_envs or ParallelEnvs), the checkpoint format
  (:func:`~posc_env.rl.sb3.load_checkpoint`, no pickle read) and the learned policies;
- :mod:`posc_env.rl.checkpoint` -- checkpoint folders read as untrusted data (bounded reads, no
  import or unpickling of anything a file names, network sizes limited, the scenario pinned by
  content) and written atomically; shared by the loaders of :mod:`~posc_env.rl.sb3`,
  :mod:`~posc_env.rl.residual` and :mod:`~posc_env.rl.marl`;
- :mod:`posc_env.rl.torchrl` -- TorchRL: a documented agent grouping and a native batched env;
- :mod:`posc_env.rl.rllib` -- RLlib: the env as ``ParallelPettingZooEnv`` and a policy mapping.
"""
