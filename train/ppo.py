"""PPO with parameter sharing on posc_env (CleanRL-style script around stable-baselines3's PPO).

    python -m train.ppo --seed 0                        # saves to runs/<run name>/
    python -m train.ppo --seed 0 --save-dir checkpoints/ppo_s0  # replace a shipped checkpoint
    python -m train.ppo --scenario my.yaml              # your own scenario file
    python -m train.ppo --mode independent              # one learner per agent (train.common)
    python -m train.ppo --residual --save-dir checkpoints/residual_s0  # residual RL
    python -m train.ppo --lagrangian true --exp-name ppo_lag --save-dir checkpoints/ppo_lag_s0

Every agent of every env copy is one slot of :class:`posc_env.rl.sb3.SharedPolicyVecEnv`; one
network (with a one-hot agent id in its input) acts for all of them. Writes TensorBoard logs to
``runs/<run_name>``, and ``model.zip``, ``normalizer.json``, ``progress.csv`` and
``config.json`` (all arguments, the env, the git commit, wall time) to ``--save-dir`` (default:
the run's own folder, ``runs/<run_name>``). The benchmark loads ``checkpoints/ppo_s<seed>``;
only an explicit ``--save-dir checkpoints/ppo_s<seed>`` replaces it.

The defaults from ``learning_rate`` to ``net_width`` and ``normalize``/``norm_reward`` are the
best trial of the Optuna study ``results/tuning/ppo`` (``python -m train.tune --algo ppo``: 16
trials x 150k agent-steps, floats rounded to 3 digits); they replaced hand-set ones (lr 3e-4
constant, n_steps 128, 10 epochs, gamma 0.95, GAE 0.95, clip 0.2, no entropy, grad clip 0.5,
width 64, VecNormalize on, 2M agent-steps) because they beat them on the study's objective at
the training budget (results/tuning/README.md).

``--lagrangian true``: PPO-Lagrangian (:mod:`train.lagrangian`), positivity as a constraint
instead of a reward penalty. The policy maximises ``r - lambda * c`` with ``c`` each agent's
cost from infos (its positivity violation, Safety-Gymnasium's ``infos[agent]["cost"]``) and
the training envs' own penalty off (``positivity_weight=0``); after each rollout
``lambda <- max(0, lambda + lagrange_lr * (J_c - cost_budget))``, ``J_c`` the mean per-agent
episode cost. progress.csv logs ``lagrangian/lambda`` and ``lagrangian/episode_cost`` per
rollout, config.json's ``lagrangian`` the settings, ``positivity_weight=0`` and the final
multiplier; the checkpoint is an ordinary PPO one (``load_checkpoint`` loads it). The
benchmark loads ``checkpoints/ppo_lag_s<seed>``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from scripts import cli
from scripts.threads import limit_blas_threads
from train import common

PROG = "python -m train.ppo"


@dataclass
class Args(common.EnvArgs):
    exp_name: str = "ppo"
    """name of this experiment (part of the run name)"""
    seed: int = 0
    """seed of torch, numpy, python and the envs (copy c gets seed + c)"""
    mode: str = "shared"
    """'shared' (one network for all agents) or 'independent' (one learner per agent)"""
    total_timesteps: int = 500_000
    """agent-steps to train for (each env step of a copy counts 8, one per agent; 500k: the tuned
    settings cost twice as much per step as the former defaults, which trained 2M)"""
    num_envs: int = cli.renamed(2, "n_envs")
    """env copies run side by side (slots = 8 * num_envs; --n-envs: its deprecated name)"""
    vector_env: str = "auto"
    """step the copies as batched posc_env.vector_envs (one per disturbance; slots grouped by
    disturbance instead of alternating; same env): 'true', 'false', or 'auto' (batched from
    common.VECTOR_FROM = 8 copies on, where python -m scripts.throughput measures it faster)"""
    action_scale: float = common.ACTION_SCALE
    """input magnitude that the action 1.0 stands for (u_i = action_scale * a_i)"""
    residual: bool = False
    """residual RL: the action is a correction to the certified reference controller (sampled
    design), u_i = shield(u_ref,i + residual_scale * a_i) with state feedback; with
    --observation output the output-feedback design and a one-sided correction
    u_ref,i + residual_scale * max(a_i, 0) (posc_env.rl.residual; the benchmark loads
    checkpoints/residual_s<seed>)"""
    residual_scale: float = 2.0
    """with --residual: input magnitude that the correction 1.0 stands for (replaces
    action_scale; 2 = 10 % of action_scale, the reference's largest input is 14.1)"""
    normalize: bool = False
    """VecNormalize the observations (statistics saved with the checkpoint; tuned: off)"""
    norm_reward: bool = False
    """also VecNormalize the rewards (scale by a running std of the discounted return)"""
    reward_scale: float = 1.0
    """multiply the env's rewards by this before the learner sees them"""
    learning_rate: float = 7.07e-4
    """Adam learning rate"""
    lr_schedule: str = "linear"
    """'constant' or 'linear' (from learning_rate down to 0 over the run, rl-baselines3-zoo's
    linear_schedule)"""
    n_steps: int = 32
    """steps per slot per rollout (rollout = n_steps * 8 * num_envs agent-steps)"""
    batch_size: int = 256
    """minibatch size"""
    n_epochs: int = 5
    """epochs over each rollout"""
    gamma: float = 0.99
    """discount factor (horizon ~100 steps = 40 s)"""
    gae_lambda: float = 0.92
    """GAE lambda"""
    clip_range: float = 0.4
    """PPO clipping coefficient"""
    ent_coef: float = 4.73e-3
    """entropy bonus"""
    vf_coef: float = 0.5
    """value-loss weight"""
    max_grad_norm: float = 0.764
    """gradient-norm clip"""
    log_std_init: float = -2.0
    """initial log std of the Gaussian policy (std 0.14 of the action range, i.e. ~2.7 input)"""
    net_width: int = 128
    """units per hidden layer (two layers, separate policy and value networks)"""
    threads: int = 1
    """torch CPU threads"""
    blas_threads: str = "1"
    """BLAS threads of numpy/scipy ('default': the libraries' choice; set by re-running the
    command with OPENBLAS_NUM_THREADS, OMP_NUM_THREADS and MKL_NUM_THREADS)"""
    tensorboard: bool = True
    """write TensorBoard logs under runs_dir"""
    runs_dir: str = "runs"
    """where runs go: TensorBoard logs in <runs_dir>/<run name>, and the checkpoint too unless
    --save-dir names a folder"""
    save_dir: str = ""
    """where the checkpoint goes (default: <runs_dir>/<run name>, untracked; the benchmark loads
    checkpoints/ppo_s<seed>, which --save-dir checkpoints/ppo_s<seed> replaces)"""
    progress_bar: bool = True
    """show SB3's progress bar (tqdm + rich)"""
    lagrangian: bool = False
    """PPO-Lagrangian (train.lagrangian): maximise r - lambda * cost, the cost each agent's
    positivity violation, lambda >= 0 raised after each rollout while the mean episode cost
    exceeds --cost-budget; the training envs' reward penalty is off (positivity_weight=0)"""
    cost_budget: float = 0.0
    """with --lagrangian: the budget d of the mean per-agent episode cost (0: no state ever
    negative)"""
    lagrange_lr: float = 0.05
    """with --lagrangian: the multiplier's step size (lambda <- max(0, lambda + lr (J_c - d));
    0 keeps it at --lagrange-init, a fixed penalty)"""
    lagrange_init: float = 0.0
    """with --lagrangian: the multiplier's initial value"""


#: The argparse type of each option (train.common.CHECKS and PPO's own).
CHECKS = common.checks(
    Args,
    residual_scale=common.action_scale,
    lr_schedule=cli.choice(*common.LR_SCHEDULES),
    n_steps=cli.positive_int,
    batch_size=cli.integer(2),  # SB3 normalises advantages over each minibatch
    n_epochs=cli.positive_int,
    gae_lambda=cli.unit_interval,
    clip_range=cli.fraction,
    ent_coef=cli.nonnegative_float,
    vf_coef=cli.nonnegative_float,
    max_grad_norm=cli.positive_float,
    log_std_init=cli.real(-20.0, 2.0),
    cost_budget=cli.nonnegative_float,
    lagrange_lr=cli.nonnegative_float,
    lagrange_init=cli.nonnegative_float,
)


def make_model(args: Args, venv, logger=None):
    from stable_baselines3 import PPO

    model = PPO(
        "MlpPolicy",
        venv,
        learning_rate=common.learning_rate(args),
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.n_epochs,
        gamma=args.gamma,
        gae_lambda=args.gae_lambda,
        clip_range=args.clip_range,
        ent_coef=args.ent_coef,
        vf_coef=args.vf_coef,
        max_grad_norm=args.max_grad_norm,
        policy_kwargs={
            "log_std_init": args.log_std_init,
            "net_arch": {"pi": [args.net_width] * 2, "vf": [args.net_width] * 2},
        },
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    if logger is not None:
        model.set_logger(logger)
    return model


def main(argv: list[str] | None = None) -> dict:
    argv = sys.argv[1:] if argv is None else argv
    args = common.parse_args(Args, argv, __doc__.split("\n")[0], prog=PROG, checks=CHECKS)

    def learn(model, venv):
        callback = None
        if args.lagrangian:
            from train import lagrangian

            callback = lagrangian.LagrangeCallback(venv, args.max_cycles)
        model.learn(
            total_timesteps=args.total_timesteps,
            callback=callback,
            progress_bar=args.progress_bar,
        )
        common.plain_learning_rate(model, args)
        return None if callback is None else lagrangian.record(callback, args)

    return common.train(args, "ppo", make_model, learn, args.n_steps, argv)


if __name__ == "__main__":
    limit_blas_threads("train.ppo", sys.argv[1:])
    cli.main(main, PROG)
