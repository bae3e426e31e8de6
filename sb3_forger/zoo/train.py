"""
Train ForgERDQN with the RL Baselines3 Zoo: ``python -m sb3_forger.zoo.train --algo forger_dqn --env LunarLander-v2``.

This registers the ``forger_dqn`` and ``dqfd`` algorithms (:func:`sb3_forger.zoo.register_zoo`) and runs rl_zoo3's
own ``train()`` with the command line untouched, so every zoo flag works (``-n``, ``--seed``, ``--eval-freq``,
``--eval-episodes``, ``--tensorboard-log``, ``--save-freq``, ``-params key:value``, ``--trained-agent``,
``-optimize``, ...). Without ``-conf``/``--conf-file`` the hyperparameters come from the package's
``sb3_forger/zoo/hyperparams/<algo>.yml``. See ``docs/zoo.md``.
"""

from typing import List, Optional

__all__ = ["main"]


def main(argv: Optional[List[str]] = None) -> None:
    """
    Run rl_zoo3's training script with ForgERDQN registered.

    :param argv: Command-line arguments without the program name (default: ``sys.argv[1:]``).
    """
    import rl_zoo3.train

    from sb3_forger.zoo import run_zoo_script

    run_zoo_script(rl_zoo3.train.train, argv, "sb3_forger.zoo.train")


if __name__ == "__main__":
    main()
